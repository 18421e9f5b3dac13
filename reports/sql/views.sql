-- The views every table reads: each aggregate of the per-pair rows is defined here, once.
-- build_database (xspec/evaluation/results.py) creates them in reports/results.duckdb.
-- Per method: the classical pipeline's feature metrics (per-pair means over the pairs where they
-- are defined, as numpy's nanmean) and mAP: all matches of a method pooled into one ranking by
-- ascending descriptor distance (ties in file order, idx),
--   AP = sum over ranks k of precision@k * [match k correct] / (number of correct matches),
-- 0 when no match is correct, NULL without matches
-- (xspec.evaluation.feature_metrics.average_precision).
CREATE VIEW method_features AS
WITH ranked AS (
    SELECT method, correct, sum(correct::INTEGER) OVER w AS hits, row_number() OVER w AS k
    FROM matches
    WINDOW w AS (PARTITION BY method ORDER BY distance, idx
                 ROWS BETWEEN UNBOUNDED PRECEDING AND CURRENT ROW)
),
ap AS (
    SELECT method,
        CASE WHEN count_if(correct) = 0 THEN 0.0
            ELSE sum(CASE WHEN correct THEN hits / k END) / count_if(correct) END AS map
    FROM ranked GROUP BY method
),
per_pair AS (
    SELECT method, count(*) AS pairs, avg(n_keypoints) AS n_keypoints,
        avg(repeatability) AS repeatability, avg(matching_score) AS matching_score,
        avg(mma) AS mma
    FROM features GROUP BY method
)
SELECT method, pairs, n_keypoints, repeatability, matching_score, mma, ap.map
FROM per_pair LEFT JOIN ap USING (method);
-- Per method, pipeline of the method and eps of the run's evaluate.thresholds.success_px:
-- success = share of the method's test pairs with ACE < eps px, a failed estimate counting as a
-- failure (never dropped); a method that was not run has pairs = 0 and NULL success.
CREATE VIEW method_success AS
WITH eps AS (
    SELECT unnest(CAST(params -> '$.evaluate.thresholds.success_px' AS DOUBLE[])) AS eps
    FROM (SELECT params FROM runs ORDER BY created DESC LIMIT 1)
),
targets AS (
    SELECT method, position, kind, unnest(pipelines) AS pipeline, not_run FROM methods
)
SELECT
    t.pipeline, t.method, t.kind, t.position, e.eps,
    count(r.pair) AS pairs,
    count_if(NOT r.failed AND r.ace < e.eps) AS successes,
    CASE WHEN count(r.pair) > 0
        THEN count_if(NOT r.failed AND r.ace < e.eps) / count(r.pair) END AS success,
    t.not_run
FROM targets t
CROSS JOIN eps e
LEFT JOIN registration r ON r.method = t.method AND r.pipeline = t.pipeline
GROUP BY t.pipeline, t.method, t.kind, t.position, e.eps, t.not_run;
