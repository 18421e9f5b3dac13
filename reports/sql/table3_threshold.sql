-- Table III: MultiPoint's detection-threshold sweep on the classical pipeline: the learned
-- methods that use the `multipoint` checkpoint, by decreasing heatmap threshold (the
-- method's options.threshold, default 1.5e-2). Metrics as in table2_features.sql.
-- Columns: threshold, method, pairs, n_keypoints, repeatability, matching_score, mma, map,
-- not_run.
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
    m.threshold, m.method, coalesce(f.pairs, 0) AS pairs, f.n_keypoints, f.repeatability,
    f.matching_score, f.mma, ap.map, m.not_run
FROM methods m
LEFT JOIN per_pair f USING (method)
LEFT JOIN ap USING (method)
WHERE m.kind = 'learned'
    AND list_contains(m.pipelines, 'classical')
    AND m.source = (SELECT source FROM methods WHERE method = 'multipoint')
ORDER BY m.threshold DESC, m.position
