-- Table IV: the task-loss ablation on the weighted pipeline: the variants fine-tuned from
-- MultiPoint-W (base = MultiPoint-W's losses, transfer = ours, and the corner / Frobenius
-- substitutions and additions), in params order. Success as in table1_success.sql.
-- Columns: method, pipeline, eps, pairs, successes, success, not_run.
WITH eps AS (
    SELECT unnest(CAST(params -> '$.evaluate.thresholds.success_px' AS DOUBLE[])) AS eps
    FROM (SELECT params FROM runs ORDER BY created DESC LIMIT 1)
)
SELECT
    m.method,
    'weighted' AS pipeline,
    e.eps,
    count(r.pair) AS pairs,
    count_if(NOT r.failed AND r.ace < e.eps) AS successes,
    CASE WHEN count(r.pair) > 0
        THEN count_if(NOT r.failed AND r.ace < e.eps) / count(r.pair) END AS success,
    m.not_run
FROM methods m
CROSS JOIN eps e
LEFT JOIN registration r ON r.method = m.method AND r.pipeline = 'weighted'
WHERE list_contains(m.pipelines, 'weighted')
    AND m.method IN ('base', 'transfer', 'corner', 'frobenius', 'transfer_corner',
                     'transfer_frobenius')
GROUP BY m.method, m.position, e.eps, m.not_run
ORDER BY m.position, e.eps
