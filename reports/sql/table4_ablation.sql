-- Table IV: the task-loss ablation on the weighted pipeline, one group per pretrained network
-- the variants start from (the view `ablation`: MultiPoint-W's variants as in the paper, and the
-- XFeat backbone's), its reference (no task loss) first, then params order. Success from the
-- view method_success, as in table1_success.sql.
-- Columns: init, method, pipeline, eps, pairs, successes, success, not_run.
SELECT a.init, s.method, s.pipeline, s.eps, s.pairs, s.successes, s.success, s.not_run
FROM method_success s
JOIN ablation a USING (method)
WHERE s.pipeline = 'weighted' AND a.weighted
ORDER BY a.group_position, a.task_loss, a.variant_position, s.eps
