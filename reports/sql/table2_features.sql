-- Table II: feature metrics on the classical pipeline, every method that has it (params order).
-- The metrics are the view method_features (reports/sql/views.sql): N_K, repeatability,
-- matching score and MMA as per-pair means over the pairs where they are defined, mAP as
-- MultiPoint's (all the method's matches pooled into one ranking by descriptor distance, area
-- under the interpolated precision-recall curve, recall over the ground-truth correspondences,
-- the mean of the two directions).
-- Columns: method, kind, pairs, n_keypoints, repeatability, matching_score, mma, map, not_run.
SELECT
    m.method, m.kind, coalesce(f.pairs, 0) AS pairs, f.n_keypoints, f.repeatability,
    f.matching_score, f.mma, f.map, m.not_run
FROM methods m
LEFT JOIN method_features f USING (method)
WHERE list_contains(m.pipelines, 'classical')
ORDER BY m.position
