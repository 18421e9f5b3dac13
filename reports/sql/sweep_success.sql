-- The ablation: success@eps of every method and pipeline in every experiment (and the
-- workspace) of reports/experiments.duckdb (`xspec experiments collect`), beside the loss
-- weights of the method's fine-tuning variant (lambda_T transfer, lambda_C corner, lambda_F
-- frobenius, lambda_D descriptor, lambda_K detector; a weight the variant does not set has its
-- default: 0 for the task losses, 1 for descriptor and detector; NULL for a method that is not
-- a fine-tuned network) and the params keys the experiment changed from its baseline commit.
-- The counts (successes of pairs) are given, not an interval: DuckDB has no beta quantile.
-- `xspec experiments success` runs this file and adds each row's 95 % exact binomial
-- (Clopper-Pearson) interval, low and high (xspec/report/intervals.py clopper_pearson).
WITH variant AS (
    SELECT experiment, method,
        nullif(regexp_extract(source, '^models/finetune/([A-Za-z0-9_]+)\.pt$', 1), '') AS variant
    FROM methods
),
weights AS (
    SELECT v.experiment, v.method, v.variant,
        max(CASE WHEN p.key = 'finetune.variants.' || v.variant || '.loss.transfer'
            THEN p.number END) AS lambda_t,
        max(CASE WHEN p.key = 'finetune.variants.' || v.variant || '.loss.corner'
            THEN p.number END) AS lambda_c,
        max(CASE WHEN p.key = 'finetune.variants.' || v.variant || '.loss.frobenius'
            THEN p.number END) AS lambda_f,
        max(CASE WHEN p.key = 'finetune.variants.' || v.variant || '.loss.descriptor'
            THEN p.number END) AS lambda_d,
        max(CASE WHEN p.key = 'finetune.variants.' || v.variant || '.loss.detector'
            THEN p.number END) AS lambda_k
    FROM variant v
    LEFT JOIN params p
        ON p.experiment = v.experiment AND p.key LIKE 'finetune.variants.%.loss.%'
    GROUP BY v.experiment, v.method, v.variant
)
SELECT
    s.method, s.pipeline, s.eps, s.experiment, x.changed,
    CASE WHEN w.variant IS NOT NULL THEN coalesce(w.lambda_t, 0.0) END AS lambda_t,
    CASE WHEN w.variant IS NOT NULL THEN coalesce(w.lambda_c, 0.0) END AS lambda_c,
    CASE WHEN w.variant IS NOT NULL THEN coalesce(w.lambda_f, 0.0) END AS lambda_f,
    CASE WHEN w.variant IS NOT NULL THEN coalesce(w.lambda_d, 1.0) END AS lambda_d,
    CASE WHEN w.variant IS NOT NULL THEN coalesce(w.lambda_k, 1.0) END AS lambda_k,
    s.successes, s.pairs, s.success
FROM method_success s
JOIN experiments x ON x.experiment = s.experiment
LEFT JOIN weights w ON w.experiment = s.experiment AND w.method = s.method
WHERE s.not_run IS NULL
ORDER BY s.method, s.pipeline, s.eps, lambda_t, lambda_c, lambda_f, lambda_d, lambda_k,
    s.experiment;
