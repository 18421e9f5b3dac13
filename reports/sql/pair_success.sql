-- Per-pair success, the input of the paired differences (paired_comparisons.sql names the
-- comparisons; xspec.report.intervals.paired_difference computes each difference and its
-- interval): one row per test set, method, pipeline, eps (evaluate.thresholds.success_px) and
-- test pair, pairs in key order. test_set 'test': the first test set (table registration);
-- 'second_test': the second, held-out one (second_test_registration). A failed estimate is a
-- failure.
-- Columns: test_set, method, pipeline, eps, pair, success.
WITH eps AS (
    SELECT unnest(CAST(params -> '$.evaluate.thresholds.success_px' AS DOUBLE[])) AS eps
    FROM (SELECT params FROM runs ORDER BY created DESC LIMIT 1)
),
pair_rows AS (
    SELECT 'test' AS test_set, method, pipeline, pair, failed, ace FROM registration
    UNION ALL
    SELECT 'second_test', method, pipeline, pair, failed, ace FROM second_test_registration
)
SELECT r.test_set, r.method, r.pipeline, e.eps, r.pair, NOT r.failed AND r.ace < e.eps AS success
FROM pair_rows r
CROSS JOIN eps e
ORDER BY r.test_set, r.method, r.pipeline, e.eps, r.pair
