-- Table I: registration success for every method (in params order) on each of its pipelines.
-- success = share of the method's test pairs with ACE < eps px, a failed estimate counting as a
-- failure (never dropped); eps runs over the run's evaluate.thresholds.success_px.
-- A method that was not run has pairs = 0, NULL success and its reason in not_run.
-- Columns: pipeline, method, kind, eps, pairs, successes, success, not_run.
WITH eps AS (
    SELECT unnest(CAST(params -> '$.evaluate.thresholds.success_px' AS DOUBLE[])) AS eps
    FROM (SELECT params FROM runs ORDER BY created DESC LIMIT 1)
),
targets AS (
    SELECT method, position, kind, unnest(pipelines) AS pipeline, not_run FROM methods
)
SELECT
    t.pipeline,
    t.method,
    t.kind,
    e.eps,
    count(r.pair) AS pairs,
    count_if(NOT r.failed AND r.ace < e.eps) AS successes,
    CASE WHEN count(r.pair) > 0
        THEN count_if(NOT r.failed AND r.ace < e.eps) / count(r.pair) END AS success,
    t.not_run
FROM targets t
CROSS JOIN eps e
LEFT JOIN registration r ON r.method = t.method AND r.pipeline = t.pipeline
GROUP BY t.pipeline, t.method, t.kind, t.position, e.eps, t.not_run
ORDER BY t.pipeline, t.position, e.eps
