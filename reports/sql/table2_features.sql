-- Table II: feature metrics on the classical pipeline, every method that has it (params order).
-- N_K, repeatability, matching score and MMA are per-pair means over the pairs where they are
-- defined (as numpy's nanmean). mAP pools the matches of all pairs of a method into one ranking
-- by ascending descriptor distance (ties in file order, idx) and is
--   AP = sum over ranks k of precision@k * [match k correct] / (number of correct matches),
-- 0 when no match is correct, NULL without matches: xspec.feature_metrics.average_precision.
-- Columns: method, kind, pairs, n_keypoints, repeatability, matching_score, mma, map, not_run.
WITH ranked AS (
    SELECT
        method,
        correct,
        sum(correct::INTEGER) OVER w AS hits,
        row_number() OVER w AS k
    FROM matches
    WINDOW w AS (PARTITION BY method ORDER BY distance, idx
                 ROWS BETWEEN UNBOUNDED PRECEDING AND CURRENT ROW)
),
ap AS (
    SELECT
        method,
        CASE WHEN count_if(correct) = 0 THEN 0.0
            ELSE sum(CASE WHEN correct THEN hits / k END) / count_if(correct) END AS map
    FROM ranked
    GROUP BY method
),
per_pair AS (
    SELECT
        method,
        count(*) AS pairs,
        avg(n_keypoints) AS n_keypoints,
        avg(repeatability) AS repeatability,
        avg(matching_score) AS matching_score,
        avg(mma) AS mma
    FROM features
    GROUP BY method
)
SELECT
    m.method, m.kind, coalesce(f.pairs, 0) AS pairs, f.n_keypoints, f.repeatability,
    f.matching_score, f.mma, ap.map, m.not_run
FROM methods m
LEFT JOIN per_pair f USING (method)
LEFT JOIN ap USING (method)
WHERE list_contains(m.pipelines, 'classical')
ORDER BY m.position
