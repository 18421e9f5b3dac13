"""One method over the test protocol of a test set, its predictions written to one file.

The glue of the ``predict@<method>`` stage (the first test set) and of the ``second_test``
stage (the second, held-out one), so that both run the same code: the method and its pipelines
built from params, the protocol pairs of the subset, :func:`~xspec.evaluation.predict.predict`
and :func:`~xspec.evaluation.predict.write_predictions`. A method that cannot run
(:class:`~xspec.methods.MethodNotRun`, e.g. SuperPoint without its weights) writes a file that
says "not run" and why, with no pair in it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from xspec.data.split import Subset
from xspec.evaluation.predict import FILE, predict, write_predictions
from xspec.evaluation.protocol import protocol_keys, protocol_pairs
from xspec.methods import MethodNotRun
from xspec.methods.registry import build_method
from xspec.params import EvaluateMethod, EvaluateParams
from xspec.registration.interface import build_pipelines


@dataclass(frozen=True)
class MethodRun:
    """What :func:`predict_method` wrote: the file, the pairs in it and why the method was not
    run ("" if it ran)."""

    path: Path
    pairs: int
    not_run: str = ""


def predict_method(
    name: str, spec: EvaluateMethod, evaluate: EvaluateParams, subset: Subset, out_dir: str | Path
) -> MethodRun:
    """Method ``name`` (``spec``, an entry of ``evaluate.methods``) on every pipeline it has,
    over the protocol pairs of ``subset``; the predictions go to ``out_dir/predictions.h5``."""
    out = Path(out_dir) / FILE
    pipelines = build_pipelines(spec.pipelines, evaluate)
    try:
        method = build_method(name, spec, evaluate.fast_inference, evaluate.bf16)
    except MethodNotRun as err:
        write_predictions(out, name, spec.kind, spec.pipelines, [], not_run=str(err))
        return MethodRun(out, 0, str(err))
    n = len(protocol_keys(subset, evaluate))
    predictions = predict(
        name, method, pipelines, protocol_pairs(subset, evaluate), n, spec.rotation_search
    )
    count = write_predictions(
        out, name, spec.kind, spec.pipelines, predictions, rotation_search=spec.rotation_search
    )
    return MethodRun(out, count)
