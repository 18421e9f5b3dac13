-- Table IV pooled over trainings: the per-pair successes, in every experiment of
-- reports/experiments.duckdb (`xspec experiments collect`), of each task-loss variant of Table IV
-- and of the two networks it is compared with: its group's variant without a task loss
-- (`reference`, retrained in every experiment) and the pretrained network it starts from
-- (`init`, where that network is a method of the experiment). The experiments are meant to be
-- trainings of one recipe that differ only in their seed (`dvc exp run -S
-- finetune.train.seed=<k>`); `xspec experiments trainings` pools them per test pair
-- (xspec/report/pooled_tests.py). Weighted pipeline; eps from each experiment's
-- evaluate.thresholds.success_px; a failed estimate is a failure.
-- Columns: experiment, method, reference, eps, pair, success, reference_success.
WITH eps AS (
    SELECT experiment,
        unnest(CAST(params -> '$.evaluate.thresholds.success_px' AS DOUBLE[])) AS eps
    FROM runs
),
outcome AS (
    SELECT r.experiment, r.method, r.pair, e.eps, NOT r.failed AND r.ace < e.eps AS success
    FROM registration r JOIN eps e ON e.experiment = r.experiment
    WHERE r.pipeline = 'weighted'
),
comparison AS (
    SELECT experiment, group_position, variant_position, 0 AS against, method, reference
    FROM ablation WHERE task_loss AND reference IS NOT NULL
    UNION ALL
    SELECT experiment, group_position, variant_position, 1, method, init
    FROM ablation WHERE task_loss
)
SELECT c.experiment, c.method, c.reference, m.eps, m.pair, m.success,
    r.success AS reference_success
FROM comparison c
JOIN outcome m ON m.experiment = c.experiment AND m.method = c.method
JOIN outcome r ON r.experiment = c.experiment AND r.method = c.reference AND r.pair = m.pair
    AND r.eps = m.eps
ORDER BY c.group_position, c.against, c.variant_position, m.eps, c.experiment, m.pair
