-- The views every table reads: each aggregate of the per-pair rows is defined here, once.
-- build_database (xspec/evaluation/results.py) creates them in reports/results.duckdb.
-- Per method: the classical pipeline's feature metrics (per-pair means over the pairs where they
-- are defined, as numpy's nanmean) and mAP as MultiPoint's evaluation code computes it
-- (ethz-asl/multipoint, multipoint/utils/evaluation.py: compute_descriptor_metrics, compute_mAP),
-- for each direction d of the two, source -> target (st) and target -> source (ts):
--   all matches of all the method's pairs pooled into one ranking by ascending descriptor
--   distance (ties in file order, idx; a mutual nearest neighbour is the same match with the
--   same distance in both directions, so both share the ranking);
--   correct_d: `correct` (error in target pixels) for st, `correct_source` (source pixels) ts;
--   N_d: the ground-truth correspondences summed over the pairs (n_gt_source for st,
--   n_gt_target for ts: keypoints with a detection of the other image within correct_px);
--   precision@k = (correct_d among the first k) / k, recall@k = (correct_d among them) / N_d;
--   interpolated precision p_d(k) = max over j >= k of precision@j;
--   AP_d = sum over k of p_d(k) * (recall@k - recall@(k-1)) = sum of p_d(k) at the correct_d
--   ranks / N_d, and 0 without a correct_d match (MultiPoint's curve ends at (recall 1,
--   precision 0), so no match or no correspondence also gives 0);
--   map = (AP_st + AP_ts) / 2, over every method with feature rows.
CREATE VIEW method_features AS
WITH ranked AS (
    SELECT method, correct, correct_source, row_number() OVER w AS k,
        sum(correct::INTEGER) OVER w AS hits_st, sum(correct_source::INTEGER) OVER w AS hits_ts
    FROM matches
    WINDOW w AS (PARTITION BY method ORDER BY distance, idx
                 ROWS BETWEEN UNBOUNDED PRECEDING AND CURRENT ROW)
),
interpolated AS (
    SELECT method, correct, correct_source,
        max(hits_st / k) OVER v AS p_st, max(hits_ts / k) OVER v AS p_ts
    FROM ranked
    WINDOW v AS (PARTITION BY method ORDER BY k
                 ROWS BETWEEN CURRENT ROW AND UNBOUNDED FOLLOWING)
),
area AS (
    SELECT method, sum(CASE WHEN correct THEN p_st ELSE 0 END) AS area_st,
        sum(CASE WHEN correct_source THEN p_ts ELSE 0 END) AS area_ts
    FROM interpolated GROUP BY method
),
per_pair AS (
    SELECT method, count(*) AS pairs, avg(n_keypoints) AS n_keypoints,
        avg(repeatability) AS repeatability, avg(matching_score) AS matching_score,
        avg(mma) AS mma, sum(n_gt_source) AS n_gt_st, sum(n_gt_target) AS n_gt_ts
    FROM features GROUP BY method
)
SELECT method, pairs, n_keypoints, repeatability, matching_score, mma,
    (coalesce(area_st / nullif(n_gt_st, 0), 0.0)
        + coalesce(area_ts / nullif(n_gt_ts, 0), 0.0)) / 2 AS map
FROM per_pair LEFT JOIN area USING (method);
-- Per test set, method, pipeline of the method and eps of the run's
-- evaluate.thresholds.success_px: success = share of the method's pairs of that test set with
-- ACE < eps px, a failed estimate counting as a failure (never dropped); a method that was not
-- run has pairs = 0 and NULL success. test_set 'test': the test set of data.test_images (tables
-- methods and registration); 'second_test': the second, held-out test set (second_test_methods
-- and second_test_registration, the same columns). method_success and second_test_success below
-- are its rows of one test set each, so both share this one definition.
CREATE VIEW test_set_success AS
WITH eps AS (
    SELECT unnest(CAST(params -> '$.evaluate.thresholds.success_px' AS DOUBLE[])) AS eps
    FROM (SELECT params FROM runs ORDER BY created DESC LIMIT 1)
),
targets AS (
    SELECT 'test' AS test_set, method, position, kind, unnest(pipelines) AS pipeline, not_run
    FROM methods
    UNION ALL
    SELECT 'second_test', method, position, kind, unnest(pipelines), not_run
    FROM second_test_methods
),
pair_rows AS (
    SELECT 'test' AS test_set, method, pipeline, pair, failed, ace FROM registration
    UNION ALL
    SELECT 'second_test', method, pipeline, pair, failed, ace FROM second_test_registration
)
SELECT
    t.test_set, t.pipeline, t.method, t.kind, t.position, e.eps,
    count(r.pair) AS pairs,
    count_if(NOT r.failed AND r.ace < e.eps) AS successes,
    CASE WHEN count(r.pair) > 0
        THEN count_if(NOT r.failed AND r.ace < e.eps) / count(r.pair) END AS success,
    t.not_run
FROM targets t
CROSS JOIN eps e
LEFT JOIN pair_rows r
    ON r.test_set = t.test_set AND r.method = t.method AND r.pipeline = t.pipeline
GROUP BY t.test_set, t.pipeline, t.method, t.kind, t.position, e.eps, t.not_run;
-- The first test set's rows (Tables I and IV, metrics/report.json).
CREATE VIEW method_success AS
SELECT * EXCLUDE (test_set) FROM test_set_success WHERE test_set = 'test';
-- The second test set's rows (the table "Second test set").
CREATE VIEW second_test_success AS
SELECT * EXCLUDE (test_set) FROM test_set_success WHERE test_set = 'second_test';

-- Table IV's ablations: every fine-tuning variant (table `variants`, params order), grouped by the
-- pretrained network it starts from (`init`: multipoint_w for the paper's, xfeat_thermal for the
-- XFeat backbone's). `position` is the evaluate.methods position of the learned method of the
-- variant's name (the study's convention for models/finetune/<variant>.pt), NULL if there is
-- none; `weighted` whether that method has the weighted pipeline. `reference` is the group's
-- first variant without a task loss (lambda_C = lambda_F = lambda_T = 0), `task_loss` whether
-- the variant has one. Only groups with a task-loss variant are kept (MultiPoint's own
-- fine-tuning is Table I's row, not an ablation).
CREATE VIEW ablation AS
WITH grouped AS (
    SELECT v.init, v.variant AS method, v.position AS variant_position, m.position,
        coalesce(list_contains(m.pipelines, 'weighted'), false) AS weighted,
        v.corner + v.frobenius + v.transfer > 0 AS task_loss
    FROM variants v
    LEFT JOIN methods m ON m.method = v.variant AND m.kind = 'learned'
),
refs AS (
    SELECT init, arg_min(method, variant_position) AS reference FROM grouped
    WHERE NOT task_loss GROUP BY init
)
SELECT g.init, g.method, g.variant_position, g.position, g.weighted, g.task_loss, r.reference,
    min(g.variant_position) OVER (PARTITION BY g.init) AS group_position
FROM grouped g
LEFT JOIN refs r USING (init)
WHERE g.init IN (SELECT init FROM grouped WHERE task_loss);
