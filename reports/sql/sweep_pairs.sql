-- The test pairs where two experiments (or an experiment and the workspace) of
-- reports/experiments.duckdb disagree: for the same method, pipeline, pair and success threshold
-- eps (each experiment's evaluate.thresholds.success_px), one registers it (ACE < eps, not
-- failed) and the other does not. Only these discordant pairs move a paired difference in
-- success (see reports/sql/paired_comparisons.sql). One row per such pair and ordered couple
-- experiment_a < experiment_b, with both ACEs (px, inf for a failure).
WITH eps AS (
    SELECT experiment,
        unnest(CAST(params -> '$.evaluate.thresholds.success_px' AS DOUBLE[])) AS eps
    FROM runs
),
outcome AS (
    SELECT r.experiment, r.method, r.pipeline, r.pair, r.ace, e.eps,
        NOT r.failed AND r.ace < e.eps AS success
    FROM registration r JOIN eps e ON e.experiment = r.experiment
)
SELECT a.method, a.pipeline, a.eps, a.pair,
    a.experiment AS experiment_a, b.experiment AS experiment_b,
    a.ace AS ace_a, b.ace AS ace_b, a.success AS success_a, b.success AS success_b
FROM outcome a
JOIN outcome b
    ON b.method = a.method AND b.pipeline = a.pipeline AND b.pair = a.pair AND b.eps = a.eps
    AND a.experiment < b.experiment
WHERE a.success <> b.success
ORDER BY a.method, a.pipeline, a.eps, a.pair, a.experiment, b.experiment;
