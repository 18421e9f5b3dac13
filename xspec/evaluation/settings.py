"""What one method's predictions read of params.yaml, written as one file per method.

The ``predict_settings`` stage writes ``results/settings/<method>.json`` for every method of
``evaluate.methods``: the test protocol (:data:`PROTOCOL`), the method's entry, and the
settings of the pipelines it runs (``evaluate.<pipeline>``), nothing else. Each
``predict@<method>`` stage depends on its own file rather than on every key of ``evaluate``, so
a change of ``evaluate.weighted`` reruns the methods on the weighted pipeline and not the
classical-only ones: DVC skips a stage whose dependencies hash as before. The predict stage
checks its file against params.yaml before it runs (:func:`check_settings`), so a file written
from other params is an error, never a silent stale dependency.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from xspec.atomic import write_text
from xspec.errors import UserError
from xspec.params import EvaluateParams
from xspec.registration.interface import pipeline_settings

# The keys of ``evaluate`` that every method's predictions read (the protocol pairs and the
# network's inference path); ``thresholds`` is the score stage's.
PROTOCOL = ("seed", "source_spectrum", "max_pairs", "homography", "fast_inference", "bf16")


def method_settings(name: str, evaluate: EvaluateParams) -> dict[str, Any]:
    """The settings ``predict@<name>`` runs with, as JSON-able values: ``protocol`` (the
    :data:`PROTOCOL` keys), ``method`` (its ``evaluate.methods`` entry) and ``pipelines`` (each
    of its pipelines' settings, in its order)."""
    spec = evaluate.methods[name]
    return {
        "protocol": evaluate.model_dump(mode="json", include=set(PROTOCOL)),
        "method": {"name": name, **spec.model_dump(mode="json")},
        "pipelines": {
            p: pipeline_settings(p, evaluate).model_dump(mode="json") for p in spec.pipelines
        },
    }


def settings_text(name: str, evaluate: EvaluateParams) -> str:
    """:func:`method_settings` as the file holds it (sorted keys, so equal settings are equal
    bytes)."""
    return json.dumps(method_settings(name, evaluate), indent=2, sort_keys=True) + "\n"


def write_settings(evaluate: EvaluateParams, out_dir: str | Path) -> list[Path]:
    """``out_dir/<method>.json`` for every method of ``evaluate.methods``; the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in evaluate.methods:
        path = out / f"{name}.json"
        write_text(path, settings_text(name, evaluate))
        paths.append(path)
    return paths


def check_settings(path: str | Path, name: str, evaluate: EvaluateParams, params_file: str) -> None:
    """Raise unless ``path`` holds the settings of method ``name`` under ``evaluate``.

    Raises:
        UserError: naming the file, the method and ``params_file`` (missing, or written from
            other params).
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(
            f"{path}: no such settings file for method {name!r} (the predict_settings stage "
            "writes it: run `dvc repro`)"
        )
    if path.read_text() != settings_text(name, evaluate):
        raise UserError(
            f"{path} does not hold {params_file}'s settings of method {name!r} (evaluate's "
            "protocol, the method's entry, its pipelines'): it was written from other params; "
            "run `dvc repro` (the predict_settings stage rewrites it)"
        )
