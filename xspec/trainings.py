"""Table IV pooled over several trainings of each fine-tuning variant.

The trainings are DVC experiments of the study that differ only in ``finetune.train.seed``
(``dvc exp run -S finetune.train.seed=1``, ...), collected into one DuckDB file by ``xspec
experiments collect``. ``reports/sql/training_pairs.sql`` gives each comparison's per-pair
successes in every experiment; here they become, per comparison and threshold, one
(trainings, pairs) array per side and :func:`xspec.report.pooled_tests.pooled_difference`
pools them with the test pair as the cluster. Holm's correction runs over every cell of the
table.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from xspec.errors import UserError
from xspec.report.exact_tests import holm_adjusted
from xspec.report.formats import markdown_table
from xspec.report.pooled_tests import PooledDifference, pooled_difference

SQL = "reports/sql/training_pairs.sql"
Comparison = tuple[str, str]  # (method, reference)


def _arrays(
    rows: Sequence[dict[str, Any]], experiments: Sequence[str]
) -> dict[tuple[Comparison, float], tuple[np.ndarray, np.ndarray]]:
    """Rows of ``training_pairs.sql`` -> {((method, reference), eps): ((K, n), (K, n))}, one
    row per experiment of ``experiments`` (in that order), pairs in key order.

    Raises:
        UserError: a comparison missing from an experiment, or scored on other pairs there.
    """
    cells: dict[tuple[Comparison, float], dict[str, dict[str, tuple[bool, bool]]]] = {}
    for r in rows:
        if r["experiment"] not in experiments:
            continue
        key = ((r["method"], r["reference"]), float(r["eps"]))
        per_exp = cells.setdefault(key, {}).setdefault(r["experiment"], {})
        per_exp[r["pair"]] = (bool(r["success"]), bool(r["reference_success"]))
    out = {}
    for key, per_exp in cells.items():
        missing = [e for e in experiments if e not in per_exp]
        if missing:
            (method, reference), _ = key
            raise UserError(
                f"{method} - {reference}: no weighted-pipeline rows in experiment(s) "
                f"{', '.join(missing)}"
            )
        pairs = sorted(per_exp[experiments[0]])
        for e in experiments:
            if sorted(per_exp[e]) != pairs:
                raise UserError(
                    f"{key[0][0]} - {key[0][1]}: experiment {e} was scored on other test pairs "
                    f"than {experiments[0]}"
                )
        method = np.array([[per_exp[e][p][0] for p in pairs] for e in experiments])
        reference = np.array([[per_exp[e][p][1] for p in pairs] for e in experiments])
        out[key] = (method, reference)
    return out


def pooled_table(
    rows: Sequence[dict[str, Any]], experiments: Sequence[str], draws: int = 10000
) -> tuple[str, dict[tuple[Comparison, float], PooledDifference]]:
    """The pooled comparisons as a markdown table, and the numbers behind it.

    Args:
        rows: rows of ``reports/sql/training_pairs.sql``.
        experiments: the experiments that are the trainings (at least one).
        draws: bootstrap draws of each interval.
    """
    if not experiments:
        raise UserError("no experiment given: name the trainings (--experiments a,b,c)")
    arrays = _arrays(rows, experiments)
    if not arrays:
        raise UserError(f"{SQL} gave no rows for experiments {', '.join(experiments)}")
    results = {key: pooled_difference(m, r, draws=draws) for key, (m, r) in arrays.items()}
    holm = dict(zip(results, holm_adjusted([d.p for d in results.values()]), strict=True))
    comparisons = list(dict.fromkeys(c for c, _ in results))
    eps = sorted({e for _, e in results})
    header = ["method − reference", "pairs", "trainings", *(f"Δ ACE < {e:g} px" for e in eps)]
    out = []
    for c in comparisons:
        first = results[(c, eps[0])]
        cells = []
        for e in eps:
            d, h = results[(c, e)], holm[(c, e)]
            text = (
                f"{d.difference:+.3f} [{d.low:+.3f}, {d.high:+.3f}] ({d.favour}:{d.against}) "
                f"p {_p(d.p)}, Holm {_p(h)}"
            )
            cells.append(f"**{text}**" if h < 0.05 else text)
        out.append([f"`{c[0]}` − `{c[1]}`", str(first.pairs), str(first.trainings), *cells])
    return markdown_table(header, out) + NOTE.format(
        k=len(experiments), experiments=", ".join(experiments), tests=len(results)
    ), results


def _p(value: float) -> str:
    return "<0.001" if value < 0.001 else f"{value:.3f}"


NOTE = """
- Pooled over {k} trainings (experiments {experiments}), the test pair as the cluster
  (`xspec/report/pooled_tests.py`): Δ is the mean over pairs of (the method's success share
  over its trainings − the reference's), with its 95 % percentile bootstrap interval over
  pairs; (a:b) counts the pairs where the method does better and worse. p is the exact
  randomization (sign-flip) test on the per-pair differences, Holm its adjusted p over the
  {tests} cells of this table; bold where Holm's p < 0.05.
- The pretrained start was trained once: its rows repeat in every experiment.
"""


SEED_KEY = "finetune.train.seed"
SEED_CHANGE = re.compile(r"^finetune\.train\.seed=\d+$")
EXPERIMENTS_SQL = f"""
SELECT x.experiment, coalesce(x.changed, '') AS changed, p.number AS seed
FROM experiments x
LEFT JOIN params p ON p.experiment = x.experiment AND p.key = '{SEED_KEY}'
WHERE x.loaded
ORDER BY x.experiment <> 'workspace', x.created, x.experiment
"""


def training_experiments(rows: Sequence[tuple[str, str, float | None]]) -> list[str]:
    """The experiments that are trainings of the workspace's recipe: (experiment, changed
    params, seed) rows -> the names whose only change from their baseline is
    ``finetune.train.seed`` (or nothing), one per seed, the first of each kept (the
    workspace first)."""
    kept: dict[float | None, str] = {}
    for name, changed, seed in rows:
        if (not changed or SEED_CHANGE.match(changed)) and seed not in kept:
            kept[seed] = name
    return list(kept.values())


def trainings_report(db: str | Path, experiments: Sequence[str] | None, sql: str | Path) -> str:
    """Run ``sql`` on the experiments database and render :func:`pooled_table`; with no
    ``experiments`` given, :func:`training_experiments` chooses them."""
    from xspec.evaluation.results import open_database, query

    if not Path(sql).is_file():
        raise UserError(f"{sql}: SQL file not found")
    con = open_database(db)
    try:
        result = query(con, Path(sql).read_text())
        names = list(experiments or training_experiments(query(con, EXPERIMENTS_SQL).rows))
    finally:
        con.close()
    rows = [dict(zip(result.columns, r, strict=True)) for r in result.rows]
    return pooled_table(rows, names)[0]
