"""The report's tables: SQL files under ``reports/sql/`` run on the results database, rendered
to markdown with the paper's published numbers (real MultiPoint data) beside ours.

Every table reads only the database (its ``runs.params`` gives the thresholds), so
``xspec query "$(cat reports/sql/table1_success.sql)"`` shows the same numbers. Success rates
carry 95 % exact binomial (Clopper–Pearson) intervals over the test pairs
(:func:`xspec.report.intervals.clopper_pearson`); the paired differences between methods
(``paired_comparisons.sql`` names them and their families, ``pair_success.sql`` gives the
per-pair successes) are decided by the exact conditional McNemar test with Holm's correction
over each table (:mod:`xspec.report.exact_tests`) and carry Tango's score interval
(:func:`xspec.report.intervals.paired_difference`), whose exact coverage at the study's number
of pairs the report states. The second, held-out
test set's table (``second_test_success.sql``) puts each method of ``second_test.methods`` on
both test sets side by side, and the paired differences between two such methods are repeated
on its pairs. A method that was not run reads "not run" in every cell, never a
number.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import duckdb
import yaml

from xspec.atomic import write_text
from xspec.evaluation.results import QueryResult, ResultsError, query
from xspec.report.exact_tests import (
    Coverage,
    discordance_grid,
    holm_adjusted,
    mcnemar_exact,
    paired_coverage,
    tango_interval,
)
from xspec.report.formats import markdown_table
from xspec.report.intervals import (
    LEVEL,
    Interval,
    PairedDifference,
    clopper_pearson,
    paired_difference,
)

NOT_RUN = "not run"
NOT_EVALUATED = "not evaluated"
SQL_FILES = (
    "table1_success.sql", "pair_success.sql", "table2_features.sql", "table3_threshold.sql",
    "table4_ablation.sql", "paired_comparisons.sql", "headline.sql", "second_test_success.sql",
)  # fmt: skip
FEATURE_KEYS = ("n_keypoints", "repeatability", "matching_score", "mma", "map")
FEATURE_HEADER = ("N_K", "Rep.", "M.Score", "MMA", "mAP")
OURS = "ours"


@dataclass(frozen=True)
class Paper:
    """The paper's numbers (``reports/paper_numbers.yaml``): a label, its test-set size, its
    success thresholds and one list of row dicts per table (``table1`` .. ``table4``)."""

    label: str
    test_pairs: int
    success_px: list[float]
    tables: dict[str, list[dict[str, Any]]]


def load_paper(path: str | Path) -> Paper:
    """Read the paper's numbers; a missing file or key raises ResultsError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise ResultsError(f"{path}: the paper's numbers file is missing")
    try:
        raw = yaml.safe_load(path.read_text())
        return Paper(
            label=str(raw["label"]),
            test_pairs=int(raw["test_pairs"]),
            success_px=[float(e) for e in raw["success_px"]],
            tables={t: list(raw[t]) for t in ("table1", "table2", "table3", "table4")},
        )
    except (yaml.YAMLError, KeyError, TypeError, ValueError) as err:
        raise ResultsError(f"{path}: not a paper-numbers file: {err!r}") from err


def run_sql_file(con: duckdb.DuckDBPyConnection, path: str | Path) -> QueryResult:
    """Run one SQL file; a missing file or a failing query raises ResultsError naming it."""
    path = Path(path)
    if not path.is_file():
        raise ResultsError(f"{path}: SQL file not found")
    try:
        return query(con, path.read_text())
    except ResultsError as err:
        raise ResultsError(f"{path}: {err}") from err


def _records(result: QueryResult) -> list[dict[str, Any]]:
    return [dict(zip(result.columns, row, strict=True)) for row in result.rows]


def run_params(con: duckdb.DuckDBPyConnection) -> dict[str, Any]:
    """The params of the database's run (``runs.params``, newest run)."""
    rows = query(con, "SELECT params FROM runs ORDER BY created DESC LIMIT 1").rows
    if not rows:
        raise ResultsError("the results database has no run (table runs is empty)")
    return json.loads(rows[0][0])


def _rate(value: float, interval: Interval) -> str:
    text = f"{value:.3f}"
    if all(math.isfinite(x) for x in interval):
        text += f" [{interval[0]:.3f}, {interval[1]:.3f}]"
    return text


def _paper_value(value: float | None) -> str:
    return "—" if value is None else f"{value:#.3g}"


def _feature(key: str, value: float | None) -> str:
    if value is None:
        return "—"
    return f"{value:.0f}" if key == "n_keypoints" else f"{value:#.3g}"


def _paper_success(row: dict[str, Any], paper: Paper, eps: Sequence[float]) -> list[str]:
    values = dict(zip(paper.success_px, row["success"], strict=True))
    return [_paper_value(values.get(e)) for e in eps]


def _success_rows(
    records: Sequence[dict[str, Any]],
) -> tuple[list[float], dict[tuple[str, str], dict[str, Any]]]:
    """Long rows (pipeline, method, eps, pairs, successes, success, not_run) -> (eps list, rows
    by (pipeline, method) with the formatted ``cells`` by eps, each rate with its
    Clopper–Pearson interval)."""
    eps = sorted({float(r["eps"]) for r in records})
    rows: dict[tuple[str, str], dict[str, Any]] = {}
    for r in records:
        row = rows.setdefault((r["pipeline"], r["method"]), {**r, "cells": {}})
        ran = r["not_run"] is None and r["pairs"] > 0
        cell = _rate(r["success"], clopper_pearson(r["successes"], r["pairs"])) if ran else NOT_RUN
        row["cells"][float(r["eps"])] = cell
    return eps, rows


def table1(records: Sequence[dict[str, Any]], paper: Paper) -> str:
    """Table I: registration success, every method and pipeline, our row then the paper's."""
    eps, rows = _success_rows(records)
    header = ["pipeline", "method", "numbers", "pairs", *(f"ACE < {e:g} px" for e in eps)]
    out: list[list[str]] = []
    paper_rows = {(p["pipeline"], p["method"]): p for p in paper.tables["table1"]}
    for pipeline in dict.fromkeys(p for p, _ in [*rows, *paper_rows]):
        for (pl, method), row in rows.items():
            if pl != pipeline:
                continue
            pairs = str(row["pairs"]) if row["not_run"] is None else NOT_RUN
            out.append([pipeline, f"`{method}`", OURS, pairs, *(row["cells"][e] for e in eps)])
            if (pipeline, method) in paper_rows:
                p = paper_rows[(pipeline, method)]
                out.append(
                    [pipeline, p["label"], paper.label, str(paper.test_pairs),
                     *_paper_success(p, paper, eps)]
                )  # fmt: skip
        for (pl, method), p in paper_rows.items():
            if pl == pipeline and (pl, method) not in rows:
                out.append(
                    [pipeline, f"`{method}`", OURS, NOT_EVALUATED, *[NOT_EVALUATED] * len(eps)]
                )
                out.append(
                    [pipeline, p["label"], paper.label, str(paper.test_pairs),
                     *_paper_success(p, paper, eps)]
                )  # fmt: skip
    return markdown_table(header, out)


TEST_SETS = {"test": "first", "second_test": "second (held out)"}


def _count_cell(r: dict[str, Any]) -> str:
    """successes/pairs, the rate and its Clopper–Pearson interval; "not run" without pairs."""
    if r["not_run"] is not None or r["pairs"] == 0:
        return NOT_RUN
    interval = clopper_pearson(r["successes"], r["pairs"])
    return f"{r['successes']}/{r['pairs']} = {_rate(r['success'], interval)}"


def second_test_table(records: Sequence[dict[str, Any]]) -> str:
    """The second test set beside the first: per method of ``second_test.methods`` and
    pipeline, one row per test set with successes/pairs and the rate's interval per eps.

    Args:
        records: rows of ``second_test_success.sql``.
    """
    eps = sorted({float(r["eps"]) for r in records})
    rows: dict[tuple[str, str, str], dict[str, Any]] = {}
    for r in records:
        row = rows.setdefault((r["pipeline"], r["method"], r["test_set"]), {**r, "cells": {}})
        row["cells"][float(r["eps"])] = _count_cell(r)
    header = ["pipeline", "method", "test set", "pairs", *(f"ACE < {e:g} px" for e in eps)]
    out = [
        [
            pipeline, f"`{method}`", TEST_SETS.get(test_set, test_set),
            str(row["pairs"]) if row["not_run"] is None else NOT_RUN,
            *(row["cells"][e] for e in eps),
        ]
        for (pipeline, method, test_set), row in rows.items()
    ]  # fmt: skip
    return markdown_table(header, out)


def _second_test_notes(params: dict[str, Any], records: Sequence[dict[str, Any]]) -> str:
    second = params.get("second_test") or {}
    flights = "; ".join(
        f"`{f['name']}` ({f['hour']:g} h, haze {f['haze']:g}, {f['pairs']} pairs)"
        for f in second.get("flights", [])
    )
    synth = params["synthesize"]
    return (
        ("" if records else "\nNo method of `second_test.methods` in the database.\n")
        + _not_run_notes([r for r in records if r["test_set"] == "second_test"])
        + "\n- The second test set is rendered once by the synthetic renderer with its own seed "
        f"(`second_test.seed` = {second.get('seed')}; `synthesize.seed` = {synth['seed']}) and "
        f"flights: {flights}, at {synth['height']}x{synth['width']} (synthetic whatever "
        "`data.source` is), and evaluated with the first test set's protocol (`evaluate`: one "
        "seeded homography per pair, the same pipelines and thresholds). Nothing else in the "
        "study reads it: no choice (method, threshold, epoch, params) is made on it.\n"
        '- Rows "first": the test set of Table I; "second (held out)": the second test set. '
        f"Cells: successes/pairs = success rate [{LEVEL:.0%} Clopper–Pearson interval]; "
        "`reports/sql/second_test_success.sql`."
    )


def _feature_cells(row: dict[str, Any]) -> list[str]:
    if row["not_run"] is not None or row["pairs"] == 0:
        return [NOT_RUN] * len(FEATURE_KEYS)
    return [_feature(k, row[k]) for k in FEATURE_KEYS]


def _paper_features(row: dict[str, Any]) -> list[str]:
    return [_feature(k, row.get(k)) for k in FEATURE_KEYS]


def table2(records: Sequence[dict[str, Any]], paper: Paper) -> str:
    """Table II: feature metrics on the classical pipeline, our row then the paper's."""
    paper_rows = {p["method"]: p for p in paper.tables["table2"]}
    header = ["method", "numbers", "pairs", *FEATURE_HEADER]
    out: list[list[str]] = []
    for r in records:
        pairs = str(r["pairs"]) if r["not_run"] is None else NOT_RUN
        out.append([f"`{r['method']}`", OURS, pairs, *_feature_cells(r)])
        if r["method"] in paper_rows:
            p = paper_rows[r["method"]]
            out.append([p["label"], paper.label, str(paper.test_pairs), *_paper_features(p)])
    return markdown_table(header, out)


def table3(records: Sequence[dict[str, Any]], paper: Paper) -> str:
    """Table III: MultiPoint's detection-threshold sweep, our row then the paper's."""
    header = ["detection threshold", "method", "numbers", "pairs", *FEATURE_HEADER]
    out: list[list[str]] = []
    for r in records:
        pairs = str(r["pairs"]) if r["not_run"] is None else NOT_RUN
        out.append([f"{r['threshold']:.2g}", f"`{r['method']}`", OURS, pairs, *_feature_cells(r)])
        for p in paper.tables["table3"]:
            if math.isclose(float(p["threshold"]), float(r["threshold"]), rel_tol=1e-6):
                out.append(
                    [str(p["label"]), "MultiPoint", paper.label, str(paper.test_pairs),
                     *_paper_features(p)]
                )  # fmt: skip
    return markdown_table(header, out)


def table4(records: Sequence[dict[str, Any]], paper: Paper) -> str:
    """Table IV: the loss ablation on the weighted pipeline, one group per pretrained network
    (``init``), our row then the paper's (the paper's rows are MultiPoint-W's variants)."""
    eps, rows = _success_rows(records)
    paper_rows = {p["method"]: p for p in paper.tables["table4"]}
    header = ["from", "losses", "numbers", "pairs", *(f"ACE < {e:g} px" for e in eps)]
    out: list[list[str]] = []
    for (_, method), row in rows.items():
        pairs = str(row["pairs"]) if row["not_run"] is None else NOT_RUN
        init = f"`{row['init']}`"
        out.append([init, f"`{method}`", OURS, pairs, *(row["cells"][e] for e in eps)])
        if method in paper_rows and row["init"] == "multipoint_w":
            p = paper_rows[method]
            out.append(
                [init, p["label"], paper.label, str(paper.test_pairs),
                 *_paper_success(p, paper, eps)]
            )  # fmt: skip
    return markdown_table(header, out)


PairKey = tuple[str, str, float]  # (method, pipeline, eps)


def _pair_outcomes(
    pair_rows: Sequence[dict[str, Any]], test_set: str
) -> dict[PairKey, dict[str, bool]]:
    """Rows of ``pair_success.sql`` of one test set -> {(method, pipeline, eps): {pair: ok}}."""
    out: dict[PairKey, dict[str, bool]] = {}
    for r in pair_rows:
        if r["test_set"] != test_set:
            continue
        key = (r["method"], r["pipeline"], float(r["eps"]))
        out.setdefault(key, {})[r["pair"]] = bool(r["success"])
    return out


@dataclass(frozen=True)
class PairedCell:
    """One comparison at one threshold: the paired difference (Tango's interval) and the exact
    conditional McNemar p on its discordant pairs."""

    difference: PairedDifference
    p: float


def _paired_cell(
    outcomes: dict[PairKey, dict[str, bool]], pipeline: str, method: str, reference: str, eps: float
) -> PairedCell:
    """The comparison ``method - reference`` at one eps; the two methods must have been scored
    on the same pairs."""
    ours, theirs = outcomes[(method, pipeline, eps)], outcomes[(reference, pipeline, eps)]
    if set(ours) != set(theirs):
        raise ResultsError(
            f"paired difference {method} - {reference} ({pipeline}): the two were scored on "
            f"different test pairs ({len(ours)} and {len(theirs)} pairs, "
            f"{len(set(ours) ^ set(theirs))} not in both)"
        )
    keys = sorted(ours)
    d = paired_difference([ours[k] for k in keys], [theirs[k] for k in keys])
    return PairedCell(d, mcnemar_exact(d.wins, d.losses))


def _p(value: float) -> str:
    return "<0.001" if value < 0.001 else f"{value:.3f}"


def _cell_text(cell: PairedCell, holm: float) -> str:
    """``+0.042 [-0.085, +0.173] (5:3) p 0.727, Holm 1.000``, bold where Holm's p < alpha."""
    d = cell.difference
    text = (
        f"{d.difference:+.3f} [{d.low:+.3f}, {d.high:+.3f}] ({d.wins}:{d.losses}) "
        f"p {_p(cell.p)}, Holm {_p(holm)}"
    )
    return f"**{text}**" if holm < 1 - LEVEL else text


def paired_table(
    comparisons: Sequence[dict[str, Any]],
    pair_rows: Sequence[dict[str, Any]],
    eps: Sequence[float],
    test_set: str = "test",
) -> str:
    """The paired differences of one family: per comparison (``paired_comparisons.sql``) and
    success threshold, method minus reference with Tango's interval, the discordant counts, the
    exact McNemar p and Holm's adjusted p over every cell of this table.

    Args:
        comparisons: rows of ``paired_comparisons.sql`` (one table's family).
        pair_rows: rows of ``pair_success.sql``.
        eps: the success thresholds (``evaluate.thresholds.success_px``).
        test_set: whose pairs: ``"test"`` (the first test set) or ``"second_test"``.
    """
    outcomes = _pair_outcomes(pair_rows, test_set)
    header = ["pipeline", "method − reference", "pairs", *(f"Δ ACE < {e:g} px" for e in eps)]
    rows: list[tuple[list[str], list[PairedCell] | None]] = []
    for c in comparisons:
        pipeline, method, reference = c["pipeline"], c["method"], c["reference"]
        label = [pipeline, f"`{method}` − `{reference}`"]
        if not c["evaluated"]:
            rows.append(([*label, NOT_EVALUATED, *[NOT_EVALUATED] * len(eps)], None))
            continue
        ran = (
            c["method_not_run"] is None
            and c["reference_not_run"] is None
            and all((m, pipeline, float(e)) in outcomes for m in (method, reference) for e in eps)
        )
        if not ran:
            rows.append(([*label, NOT_RUN, *[NOT_RUN] * len(eps)], None))
            continue
        cells = [_paired_cell(outcomes, pipeline, method, reference, float(e)) for e in eps]
        rows.append(([*label, str(cells[0].difference.pairs)], cells))
    family = [cell.p for _, cells in rows if cells for cell in cells]
    holm = iter(holm_adjusted(family))
    out = [
        text if cells is None else [*text, *(_cell_text(c, next(holm)) for c in cells)]
        for text, cells in rows
    ]
    return markdown_table(header, out) + (
        f"\n{len(family)} tests in this table's family (Holm's correction runs over them).\n"
    )


@functools.lru_cache(maxsize=8)
def interval_coverage(pairs: int) -> Coverage:
    """The exact coverage of the paired tables' interval at ``pairs`` test pairs, over true
    discordance rates up to one half (:func:`xspec.report.exact_tests.paired_coverage`)."""
    return paired_coverage(tango_interval, pairs, discordance_grid())


def paired_note(pairs: int) -> str:
    """How to read a paired table's cells, with the interval's exact coverage at ``pairs``."""
    cov = interval_coverage(pairs)
    return (
        "- Cells: success rate of the method minus that of the reference on the same test "
        f"pairs, with its {LEVEL:.0%} Tango score interval for a paired difference "
        "(`xspec.report.intervals.paired_difference`); (w:l) counts the discordant pairs, w "
        "where the method succeeds and the reference fails, l the reverse, and the difference "
        "is (w − l) / pairs. The exact conditional McNemar test decides (two-sided binomial "
        "test of w among w + l at 1/2, `xspec.report.exact_tests.mcnemar_exact`): p is its raw "
        "p-value, Holm its p adjusted by Holm's step-down correction over every cell of the "
        f"same table (Holm 1979). A bold cell is one where Holm's p < {1 - LEVEL:g}; a plain "
        "cell shows no difference, whatever its interval.\n"
        f"- The interval's exact coverage at {pairs} pairs, enumerated over every outcome "
        f"for true discordance rates (p_w, p_l) on a {cov.points}-point grid with "
        f"p_w + p_l ≤ 0.5 (`xspec.report.exact_tests.paired_coverage`): minimum "
        f"{cov.minimum:.3f} at (p_w, p_l) = ({cov.worst[0]:g}, {cov.worst[1]:g}), mean "
        f"{cov.mean:.3f}. It is an approximate {LEVEL:.0%} interval, not the test.\n"
    )


def _not_run_notes_paired(comparisons: Sequence[dict[str, Any]]) -> str:
    notes: dict[str, str] = {}
    for c in comparisons:
        for side in ("method", "reference"):
            if c[f"{side}_not_run"] is not None:
                notes[c[side]] = c[f"{side}_not_run"]
    return "".join(f"- `{m}` not run: {reason}\n" for m, reason in notes.items())


def _pairs(pair_rows: Sequence[dict[str, Any]], test_set: str) -> int:
    """The number of distinct test pairs of ``test_set`` in ``pair_success.sql``'s rows."""
    return len({r["pair"] for r in pair_rows if r["test_set"] == test_set})


def _family(comparisons: Sequence[dict[str, Any]], family: str) -> list[dict[str, Any]]:
    return [c for c in comparisons if c["family"] == family]


def table4_paired(
    comparisons: Sequence[dict[str, Any]], pair_rows: Sequence[dict[str, Any]], eps: Sequence[float]
) -> str:
    """Table IV's family: each task-loss variant minus its group's variant without a task loss
    (the paper's comparison), then minus the pretrained network it starts from."""
    kept = _family(comparisons, "table4")
    if not kept:
        return "Table IV has no task-loss variant to compare.\n"
    return (
        paired_table(kept, pair_rows, eps)
        + _not_run_notes_paired(kept)
        + "- Each task-loss variant minus its group's variant without a task loss (`base`, "
        "`xfeat_base`: the paper's Table IV comparison), then minus the pretrained network it "
        "starts from where that network is a method of the study (`xfeat_thermal`: does task "
        "training beat its start?). One training per variant. Cells as in the paired tables "
        "below.\n"
    )


def comparisons_paired(
    comparisons: Sequence[dict[str, Any]], pair_rows: Sequence[dict[str, Any]], eps: Sequence[float]
) -> str:
    """The other two families: learned methods against SIFT (Table I's claim) and the networks
    trained from XFeat's against XFeat itself, each its own table."""
    table1 = _family(comparisons, "table1")
    xfeat = _family(comparisons, "xfeat")
    parts = []
    if table1:
        parts.append(
            "### Against SIFT (Table I's claim)\n\n"
            + paired_table(table1, pair_rows, eps)
            + "\n- Each learned method (and SuperPoint) minus `sift` on the classical pipeline; "
            "`xfeat` − `sift` and `xfeat_rot` − `sift_rot`.\n"
        )
    if xfeat:
        parts.append(
            "### The networks trained from XFeat's against XFeat\n\n"
            + paired_table(xfeat, pair_rows, eps)
            + "\n- The networks trained from XFeat's (`xfeat_*`) minus XFeat's packaged network "
            "through the same extraction and pipelines (`xfeat_net`) and, on the classical "
            "pipeline, minus `xfeat_rot` and `sift_rot` (rotation search on for all).\n"
        )
    return (
        "\n".join(parts)
        + "\n"
        + _not_run_notes_paired([*table1, *xfeat])
        + paired_note(_pairs(pair_rows, "test"))
        + "- The comparisons and their families: `reports/sql/paired_comparisons.sql`.\n"
    )


def second_test_paired(
    params: dict[str, Any],
    comparisons: Sequence[dict[str, Any]],
    pair_rows: Sequence[dict[str, Any]],
    eps: Sequence[float],
) -> str:
    """The comparisons of the table above whose method and reference are both in
    ``second_test.methods``, on the second test set's pairs, with their note."""
    methods = set((params.get("second_test") or {}).get("methods", []))
    kept = [c for c in comparisons if {c["method"], c["reference"]} <= methods]
    if not kept:
        return "No comparison of the tables above has both methods in `second_test.methods`.\n"
    return (
        paired_table(kept, pair_rows, eps, "second_test")
        + "\n- The comparisons of the tables above whose two methods are both in "
        "`second_test.methods`, on the second test set's pairs (`pair_success.sql`, "
        "`test_set = 'second_test'`), one family for Holm's correction.\n"
        + paired_note(_pairs(pair_rows, "second_test"))
    )


def headline_table(records: Sequence[dict[str, Any]]) -> str:
    """Per method and pipeline: pairs, failures, median ACE, success under 10 px, seconds."""
    header = [
        "pipeline", "method", "pairs", "failed", "median ACE (px)", "ACE < 10 px",
        "s/pair features", "s/pair registration",
    ]  # fmt: skip
    out = [
        [
            r["pipeline"], f"`{r['method']}`", str(r["pairs"]), str(r["failures"]),
            f"{r['median_ace']:.1f}", f"{r['success_10']:.3f}",
            f"{r['seconds_features']:.3f}", f"{r['seconds_registration']:.3f}",
        ]
        for r in records
    ]  # fmt: skip
    return markdown_table(header, out)


def headline_metrics(table1_records: Sequence[dict[str, Any]]) -> dict[str, dict[str, dict]]:
    """The DVC metrics: {method: {pipeline: {"success@2": rate, ...}}}; not-run methods left out.

    Args:
        table1_records: rows of ``table1_success.sql``.
    """
    out: dict[str, dict[str, dict]] = {}
    for r in table1_records:
        if r["not_run"] is not None or r["pairs"] == 0:
            continue
        cell = out.setdefault(r["method"], {}).setdefault(r["pipeline"], {})
        cell[f"success@{float(r['eps']):g}"] = float(r["success"])
    return out


def _not_run_notes(records: Sequence[dict[str, Any]]) -> str:
    notes = {r["method"]: r["not_run"] for r in records if r["not_run"] is not None}
    return "".join(f"\n- `{m}` not run: {reason}" for m, reason in notes.items())


def _preamble(params: dict[str, Any], pairs: int, paper: Paper) -> str:
    ev = params["evaluate"]
    t = ev["thresholds"]
    return (
        "# Results\n\n"
        "Generated by the `report` stage from `reports/results.duckdb` with the SQL files in "
        "`reports/sql/`; do not edit by hand.\n\n"
        f"- Test pairs per method: {pairs} (`{params['data']['test_images']}`, "
        f"`evaluate.max_pairs` = {ev['max_pairs']}), source spectrum `{ev['source_spectrum']}`,"
        f" one seeded homography per pair (`evaluate.seed` = {ev['seed']}).\n"
        "- Success: share of the test pairs with mean corner error (ACE) below ε px at "
        "512x640; a failed estimate counts as a failure. Thresholds ε = "
        f"{', '.join(f'{e:g}' for e in t['success_px'])} (`evaluate.thresholds.success_px`).\n"
        f"- Brackets: {LEVEL:.0%} exact binomial (Clopper–Pearson) interval of the success rate "
        "over the test pairs.\n"
        f"- Feature metrics: a match is correct within {t['correct_px']:g} px "
        f"(`evaluate.thresholds.correct_px`), a keypoint repeated within "
        f"{t['repeatability_px']:g} px (`evaluate.thresholds.repeatability_px`); mAP is "
        "MultiPoint's: all matches of a method ranked by descriptor distance, the area under "
        "the interpolated precision-recall curve with recall over the ground-truth "
        f"correspondences (keypoints with a detection of the other image within "
        f"{t['correct_px']:g} px), the mean of both directions.\n"
        f'- Rows whose *numbers* read "{paper.label}" are the paper\'s published numbers, '
        f"measured on the real MultiPoint data ({paper.test_pairs} test pairs); rows reading "
        f'"{OURS}" are measured here, on this project\'s data. Compare orderings, not values.'
        "\n"
    )


def render_report(con: duckdb.DuckDBPyConnection, sql_dir: str | Path, paper: Paper) -> str:
    """All tables as one markdown document (``reports/tables.md``)."""
    sql_dir = Path(sql_dir)
    results = {name: _records(run_sql_file(con, sql_dir / name)) for name in SQL_FILES}
    params = run_params(con)
    eps = [float(e) for e in params["evaluate"]["thresholds"]["success_px"]]
    t1 = results["table1_success.sql"]
    pairs = max((r["pairs"] for r in t1), default=0)
    sections = [
        _preamble(params, pairs, paper),
        "## Table I: registration success\n\n" + table1(t1, paper)
        + _not_run_notes(t1),
        "## Second test set (held out, used for no choice)\n\n"
        + second_test_table(results["second_test_success.sql"])
        + _second_test_notes(params, results["second_test_success.sql"]),
        "## Table II: feature metrics, classical pipeline\n\n"
        + table2(results["table2_features.sql"], paper),
        "## Table III: MultiPoint detection threshold, classical pipeline\n\n"
        + table3(results["table3_threshold.sql"], paper),
        "## Table IV: task-loss ablation, weighted pipeline\n\n"
        + table4(results["table4_ablation.sql"], paper)
        + "\n### Table IV, paired: each task-loss variant against its reference and its start"
        "\n\n"
        + table4_paired(results["paired_comparisons.sql"], results["pair_success.sql"], eps),
        "## Paired differences in success\n\n"
        + comparisons_paired(results["paired_comparisons.sql"], results["pair_success.sql"],
                             eps),
        "## Paired differences on the second test set\n\n"
        + second_test_paired(params, results["paired_comparisons.sql"],
                             results["pair_success.sql"], eps),
        "## Summary per method and pipeline\n\n" + headline_table(results["headline.sql"]),
    ]  # fmt: skip
    return "\n".join(s.rstrip("\n") + "\n" for s in sections)


def write_report(
    db_path: str | Path,
    sql_dir: str | Path,
    paper_path: str | Path,
    tables_path: str | Path,
    metrics_path: str | Path,
) -> dict[str, dict[str, dict]]:
    """Write ``tables.md`` and the headline metrics JSON; returns the metrics."""
    from xspec.evaluation.results import open_database

    paper = load_paper(paper_path)
    con = open_database(db_path)
    try:
        text = render_report(con, sql_dir, paper)
        metrics = headline_metrics(_records(run_sql_file(con, Path(sql_dir) / SQL_FILES[0])))
    finally:
        con.close()
    for path, content in (
        (Path(tables_path), text),
        (Path(metrics_path), json.dumps(metrics, indent=1, sort_keys=False) + "\n"),
    ):
        write_text(path, content)
    return metrics
