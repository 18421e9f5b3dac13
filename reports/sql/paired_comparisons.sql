-- The comparisons of the "Paired differences" table: success of `method` minus success of
-- `reference` on one pipeline, both on the same test pairs, in this order:
--   1. classical pipeline, each learned method minus SIFT: every method of kind 'learned' or
--      'superpoint' that has the classical pipeline, in params order (Table I's claim that the
--      learned features beat SIFT);
--   2. weighted pipeline, each Table IV variant minus its group's reference (the view
--      `ablation`: base for MultiPoint-W's variants, xfeat_base for the XFeat backbone's), in
--      table4_ablation.sql's order (Table IV's claims about the task losses), then minus the
--      pretrained network it starts from (the group's init, where that network is a method of
--      evaluate.methods: xfeat_thermal; the paper's question);
--   3. the XFeat backbone against XFeat itself, rotation search on for both: each learned
--      method named xfeat_* (by the study's convention, the networks we trained from XFeat's),
--      minus xfeat_net (XFeat's packaged network, same extraction and pipelines) on each
--      pipeline, and on the classical pipeline minus xfeat_rot (XFeat's own extraction) and
--      sift_rot. Methods not in evaluate.methods are left out of group 3;
--   4. classical pipeline, XFeat's own extraction minus SIFT: xfeat - sift, xfeat_rot - sift_rot.
-- evaluated: both methods are in evaluate.methods with this pipeline; method_not_run and
-- reference_not_run: the reason a method was not run (NULL if it ran, or is not evaluated).
-- family: the table a comparison belongs to, the family Holm's correction runs over: 'table1'
-- (groups 1 and 4), 'table4' (group 2), 'xfeat' (group 3).
-- Columns: family, pipeline, method, reference, evaluated, method_not_run, reference_not_run.
WITH wanted AS (
    SELECT 1 AS grp, position AS pos, 'classical' AS pipeline, method, 'sift' AS reference
    FROM methods
    WHERE kind IN ('learned', 'superpoint') AND list_contains(pipelines, 'classical')
        AND method <> 'sift'
    UNION ALL
    SELECT 2, group_position * 1000 + variant_position, 'weighted', method, reference
    FROM ablation WHERE task_loss AND reference IS NOT NULL
    UNION ALL
    SELECT 2, group_position * 1000 + 500 + variant_position, 'weighted', method, init
    FROM ablation WHERE task_loss AND init IN (SELECT method FROM methods)
    UNION ALL
    SELECT 3, m.position * 10 + k.k, k.pipeline, m.method, k.reference
    FROM methods m
    CROSS JOIN (VALUES (0, 'weighted', 'xfeat_net'), (1, 'classical', 'xfeat_net'),
                       (2, 'classical', 'xfeat_rot'), (3, 'classical', 'sift_rot'))
        AS k(k, pipeline, reference)
    WHERE m.kind = 'learned' AND m.method LIKE 'xfeat\_%' ESCAPE '\' AND m.method <> 'xfeat_net'
        AND m.method <> 'xfeat_rot' AND list_contains(m.pipelines, k.pipeline)
        AND k.reference IN (SELECT method FROM methods)
    UNION ALL
    SELECT 4, v.k, 'classical', v.method, v.reference
    FROM (VALUES (0, 'xfeat', 'sift'), (1, 'xfeat_rot', 'sift_rot')) AS v(k, method, reference)
    WHERE v.method IN (SELECT method FROM methods) AND v.reference IN (SELECT method FROM methods)
)
SELECT
    CASE w.grp WHEN 2 THEN 'table4' WHEN 3 THEN 'xfeat' ELSE 'table1' END AS family,
    w.pipeline, w.method, w.reference,
    coalesce(list_contains(m.pipelines, w.pipeline) AND list_contains(r.pipelines, w.pipeline),
             false) AS evaluated,
    m.not_run AS method_not_run, r.not_run AS reference_not_run
FROM wanted w
LEFT JOIN methods m ON m.method = w.method
LEFT JOIN methods r ON r.method = w.reference
ORDER BY w.grp, w.pos
