-- Table III: MultiPoint's detection-threshold sweep on the classical pipeline: the learned
-- methods that use the `multipoint` checkpoint, by decreasing heatmap threshold (the
-- method's options.threshold, default 1.5e-2). Metrics from the view method_features, as in
-- table2_features.sql.
-- Columns: threshold, method, pairs, n_keypoints, repeatability, matching_score, mma, map,
-- not_run.
SELECT
    m.threshold, m.method, coalesce(f.pairs, 0) AS pairs, f.n_keypoints, f.repeatability,
    f.matching_score, f.mma, f.map, m.not_run
FROM methods m
LEFT JOIN method_features f USING (method)
WHERE m.kind = 'learned'
    AND list_contains(m.pipelines, 'classical')
    AND m.source = (SELECT source FROM methods WHERE method = 'multipoint')
ORDER BY m.threshold DESC, m.position
