-- Headline per method and pipeline: pairs, failed estimates, median ACE over all pairs
-- (a failure is +inf, so the median is inf when more than half fail), the share under 10 px,
-- and the mean seconds per pair for the features (both images) and the registration.
-- Methods that were not run are left out. Columns: method, pipeline, pairs, failures,
-- median_ace, success_10, seconds_features, seconds_registration.
SELECT
    r.method,
    r.pipeline,
    count(*) AS pairs,
    count_if(r.failed) AS failures,
    median(r.ace) AS median_ace,
    avg((NOT r.failed AND r.ace < 10)::INTEGER) AS success_10,
    avg(r.seconds_features) AS seconds_features,
    avg(r.seconds_registration) AS seconds_registration
FROM registration r
JOIN methods m USING (method)
GROUP BY r.method, r.pipeline, m.position
ORDER BY r.pipeline, m.position
