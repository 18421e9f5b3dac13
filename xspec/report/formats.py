"""Query results as text: a markdown table, an aligned plain-text table, CSV or JSON."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from typing import Any

from xspec.errors import UserError

FORMATS = ("table", "csv", "json")


def cell(value: Any, digits: int = 6) -> str:
    """One value as text: floats with ``digits`` significant digits, NULL as empty."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub markdown table of strings (``|`` in a cell is escaped)."""

    def line(cells: Sequence[str]) -> str:
        return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"

    out = [line(header), "| " + " | ".join("---" for _ in header) + " |"]
    out += [line(r) for r in rows]
    return "\n".join(out) + "\n"


def text_table(columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """Columns padded to their widest cell, a rule under the header, a row count below."""
    cells = [[cell(v) for v in r] for r in rows]
    widths = [max([len(c), *(len(r[i]) for r in cells)]) for i, c in enumerate(columns)]

    def line(values: Sequence[str]) -> str:
        return "  ".join(v.ljust(w) for v, w in zip(values, widths, strict=True)).rstrip()

    out = [line(columns), line(["-" * w for w in widths]), *(line(r) for r in cells)]
    out.append(f"({len(rows)} row{'' if len(rows) == 1 else 's'})")
    return "\n".join(out) + "\n"


def csv_text(columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """RFC 4180 CSV with a header; floats at full precision (``repr``), NULL as empty."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for r in rows:
        writer.writerow(["" if v is None else repr(v) if isinstance(v, float) else v for v in r])
    return buffer.getvalue()


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None  # strict JSON has no inf/nan; a failed ACE also has failed = true
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)  # dates, decimals, UUIDs


def json_text(columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A JSON array of row objects; non-finite floats become null (strict JSON).

    Raises:
        UserError: two columns have the same name (an object would keep only the last).
    """
    seen: set[str] = set()
    for name in columns:
        if name in seen:
            raise UserError(
                f"column {name!r} appears twice; JSON rows need unique names: give one an alias "
                f"(... AS {name}_2)"
            )
        seen.add(name)
    records = [dict(zip(columns, (_jsonable(v) for v in r), strict=True)) for r in rows]
    return json.dumps(records, indent=1, allow_nan=False) + "\n"


def render(columns: Sequence[str], rows: Sequence[Sequence[Any]], fmt: str) -> str:
    """``fmt`` one of :data:`FORMATS`."""
    if fmt == "table":
        return text_table(columns, rows)
    if fmt == "csv":
        return csv_text(columns, rows)
    if fmt == "json":
        return json_text(columns, rows)
    raise ValueError(f"unknown format {fmt!r}; known: {', '.join(FORMATS)}")
