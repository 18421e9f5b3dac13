-- Table IV: the task-loss ablation on the weighted pipeline: the variants fine-tuned from
-- MultiPoint-W (base = MultiPoint-W's losses, transfer = ours, and the corner / Frobenius
-- substitutions and additions), in params order. Success from the view method_success, as in
-- table1_success.sql.
-- Columns: method, pipeline, eps, pairs, successes, success, not_run.
SELECT method, pipeline, eps, pairs, successes, success, not_run
FROM method_success
WHERE pipeline = 'weighted'
    AND method IN ('base', 'transfer', 'corner', 'frobenius', 'transfer_corner',
                   'transfer_frobenius')
ORDER BY position, eps
