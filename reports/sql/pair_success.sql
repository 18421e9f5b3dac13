-- Per-pair success, the input of the paired differences (paired_comparisons.sql names the
-- comparisons; xspec.report.intervals.paired_difference computes each difference and its
-- interval): one row per method, pipeline, eps (evaluate.thresholds.success_px) and test pair,
-- pairs in key order. A failed estimate is a failure.
-- Columns: method, pipeline, eps, pair, success.
WITH eps AS (
    SELECT unnest(CAST(params -> '$.evaluate.thresholds.success_px' AS DOUBLE[])) AS eps
    FROM (SELECT params FROM runs ORDER BY created DESC LIMIT 1)
)
SELECT r.method, r.pipeline, e.eps, r.pair, NOT r.failed AND r.ace < e.eps AS success
FROM registration r
CROSS JOIN eps e
ORDER BY r.method, r.pipeline, e.eps, r.pair
