-- The comparisons of the "Paired differences" table: success of `method` minus success of
-- `reference` on one pipeline, both on the same test pairs, in this order:
--   1. classical pipeline, each learned method minus SIFT: every method of kind 'learned' or
--      'superpoint' that has the classical pipeline, in params order (Table I's claim that the
--      learned features beat SIFT);
--   2. weighted pipeline, each Table IV variant minus base (MultiPoint-W's losses): the variants
--      of table4_ablation.sql, in its order (Table IV's claims about the task losses).
-- evaluated: both methods are in evaluate.methods with this pipeline; method_not_run and
-- reference_not_run: the reason a method was not run (NULL if it ran, or is not evaluated).
-- Columns: pipeline, method, reference, evaluated, method_not_run, reference_not_run.
WITH wanted AS (
    SELECT 1 AS grp, position AS pos, 'classical' AS pipeline, method, 'sift' AS reference
    FROM methods
    WHERE kind IN ('learned', 'superpoint') AND list_contains(pipelines, 'classical')
        AND method <> 'sift'
    UNION ALL
    SELECT 2, pos, 'weighted', method, 'base'
    FROM (VALUES (1, 'transfer'), (2, 'corner'), (3, 'frobenius'), (4, 'transfer_corner'),
                 (5, 'transfer_frobenius')) AS v(pos, method)
)
SELECT
    w.pipeline, w.method, w.reference,
    coalesce(list_contains(m.pipelines, w.pipeline) AND list_contains(r.pipelines, w.pipeline),
             false) AS evaluated,
    m.not_run AS method_not_run, r.not_run AS reference_not_run
FROM wanted w
LEFT JOIN methods m ON m.method = w.method
LEFT JOIN methods r ON r.method = w.reference
ORDER BY w.grp, w.pos
