-- The second test set (held out, used for no choice) beside the first: for every method of
-- second_test.methods (in params order) on each of its pipelines, its registration success on
-- both test sets at eps = 10 and 25 px, from the one definition of success, the view
-- test_set_success (reports/sql/views.sql; test_set 'test' or 'second_test'). A threshold that
-- is not in the run's evaluate.thresholds.success_px has no rows here.
-- Columns: pipeline, method, test_set, eps, pairs, successes, success, not_run.
SELECT pipeline, method, test_set, eps, pairs, successes, success, not_run
FROM test_set_success
WHERE method IN (SELECT method FROM second_test_methods) AND eps IN (10.0, 25.0)
ORDER BY pipeline, position, test_set = 'second_test', eps
