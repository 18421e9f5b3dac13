"""The registry of feature methods: name -> (class, pydantic settings of its ``options``).

Adding a method is one module in ``xspec/methods/`` that defines the class and registers it::

    @METHODS.register("mine", settings=MySettings)
    class Mine:
        name = "mine"
        def __call__(self, image: np.ndarray) -> Features: ...

Traits: ``dense`` (bool), the method's Features carry the dense maps the weighted pipeline
needs; ``context`` (tuple of names), constructor arguments that are not ``options`` but come
from the method's entry in params (a learned method's ``checkpoint``, ``name``, ``fast``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from xspec.registry import Registry

if TYPE_CHECKING:
    from xspec.methods.base import FeatureMethod
    from xspec.params import EvaluateMethod

METHODS: Registry[FeatureMethod] = Registry("feature method", "xspec.methods")


def get_method(kind: str, /, **options: Any) -> FeatureMethod:
    """The feature method ``kind`` built with ``options`` (positional-only ``kind``, so an
    option may itself be called ``name``). Context arguments of the method (a learned method's
    ``checkpoint``, ``name``, ``fast``) may be among the options.

    Raises:
        UserError: an unknown name (the message lists the known ones) or bad options.
        MethodNotRun (a UserError): the method cannot run here, e.g. SuperPoint without weights.
    """
    entry = METHODS.get(kind)
    keys = entry.traits.get("context", ())
    context = {k: options.pop(k) for k in keys if k in options}
    return METHODS.build(kind, options, **context)


def is_dense(kind: str) -> bool:
    """Whether method ``kind`` gives the dense maps of a learned network."""
    return bool(METHODS.get(kind).traits.get("dense", False))


def method_context(kind: str, name: str, source: str | Path, fast: bool) -> dict[str, Any]:
    """The context arguments method ``kind`` takes: a learned method's checkpoint (its
    ``source``), its ``name`` in results and whether it runs the fast inference copy."""
    known = {"checkpoint": source, "name": name, "fast": fast}
    return {k: known[k] for k in METHODS.get(kind).traits.get("context", ())}


def build_method(name: str, spec: EvaluateMethod, fast: bool) -> FeatureMethod:
    """The method ``name`` of ``evaluate.methods`` as the predict stage builds it.

    Raises:
        UserError: bad options; MethodNotRun: the method cannot run here.
    """
    return METHODS.build(
        spec.kind, spec.options, **method_context(spec.kind, name, spec.source, fast)
    )
