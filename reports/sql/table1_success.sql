-- Table I: registration success for every method (in params order) on each of its pipelines.
-- The view method_success (xspec/results.py): success = share of the method's test pairs with
-- ACE < eps px, a failed estimate counting as a failure (never dropped); eps runs over the run's
-- evaluate.thresholds.success_px. A method that was not run has pairs = 0, NULL success and its
-- reason in not_run.
-- Columns: pipeline, method, kind, eps, pairs, successes, success, not_run.
SELECT pipeline, method, kind, eps, pairs, successes, success, not_run
FROM method_success
ORDER BY pipeline, position, eps
