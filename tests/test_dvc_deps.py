"""Every DVC stage lists the library modules its script imports (the import closure inside
xspec/), so a change to any of them reruns the stage."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import yaml

from xspec.params import Params, load_params, read_yaml, validate_params

from .conftest import ROOT

# A registry imports every module of its package when first used (xspec.registry.Registry):
# package -> the registry's module. Code outside the package that imports the registry module
# therefore runs every module of the package.
REGISTRIES = {"xspec.methods": "xspec.methods.registry",
              "xspec.registration": "xspec.registration.interface"}  # fmt: skip
# params.py's validators import the registries to check method kinds, options and pipelines:
# that decides whether a stage may run, not what it writes, so it does not make every stage
# (synthesize, split, training) depend on every method and pipeline.
VALIDATION_ONLY = {Path("xspec/params.py"): tuple(REGISTRIES)}


def _module_file(name: str) -> Path | None:
    """xspec.a.b -> xspec/a/b.py or xspec/a/b/__init__.py (relative to ROOT), None outside."""
    if name != "xspec" and not name.startswith("xspec."):
        return None
    base = ROOT.joinpath(*name.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path.relative_to(ROOT)
    return None


def _runtime_nodes(tree: ast.AST) -> list[ast.AST]:
    """Every node except those under ``if TYPE_CHECKING:`` (never run)."""
    nodes, todo = [], [tree]
    while todo:
        node = todo.pop()
        if isinstance(node, ast.If) and getattr(node.test, "id", "") == "TYPE_CHECKING":
            todo.extend(node.orelse)
            continue
        nodes.append(node)
        todo.extend(ast.iter_child_nodes(node))
    return nodes


def _imported(path: Path) -> set[str]:
    """Modules a file imports anywhere (top level or inside functions), with their parents,
    less the validation-only ones."""
    names: set[str] = set()
    for node in _runtime_nodes(ast.parse((ROOT / path).read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    skip = VALIDATION_ONLY.get(path, ())
    names = {n for n in names if not any(n == p or n.startswith(p + ".") for p in skip)}
    with_parents = set()
    for name in names:
        parts = name.split(".")
        with_parents.update(".".join(parts[:i]) for i in range(1, len(parts) + 1))
    return with_parents


def _package_files(package: str) -> list[Path]:
    return [f.relative_to(ROOT) for f in ROOT.joinpath(*package.split(".")).glob("*.py")]


def import_closure(script: Path) -> set[Path]:
    """The xspec/ files ``script`` imports, directly or through other xspec modules, and the
    modules of every registry it uses."""
    seen: set[Path] = set()
    todo = [script]
    while todo:
        path = todo.pop()
        names = _imported(path)
        files = [f for name in names if (f := _module_file(name))]
        for package, registry in REGISTRIES.items():
            inside = Path(*package.split(".")) in path.parents
            if registry in names and not inside:
                files += _package_files(package)
        for file in files:
            if file not in seen:
                seen.add(file)
                todo.append(file)
    return seen


def _stages() -> dict[str, dict]:
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    return {name: stage.get("do", stage) for name, stage in stages.items()}


def _covered(file: Path, deps: list[str]) -> bool:
    return any(file == Path(d) or Path(d) in file.parents for d in deps)


@pytest.mark.parametrize("stage", sorted(_stages()))
def test_stage_deps_cover_its_imports(stage: str) -> None:
    spec = _stages()[stage]
    script = Path(spec["cmd"].split()[1])
    deps = [d for d in spec["deps"] if "${" not in d]
    assert str(script) in deps, f"{stage}: its script {script} is not a dependency"
    missing = sorted(str(f) for f in import_closure(script) if not _covered(f, deps))
    assert not missing, f"dvc.yaml stage {stage!r} imports but does not depend on {missing}"


def test_closure_follows_imports_inside_functions() -> None:
    closure = import_closure(Path("stages/score.py"))
    assert Path("xspec/evaluation/score.py") in closure  # imported inside main()
    assert Path("xspec/errors.py") in closure and Path("xspec/__init__.py") in closure
    assert Path("xspec/methods/sift.py") in closure  # discovered by the methods registry


def _missing_sources(params: Params, deps: list[str]) -> list[str]:
    """The sources (``evaluate.methods.<m>.source``) of the methods of ``second_test.methods``
    that ``deps`` does not cover."""
    sources = [params.evaluate.methods[m].source for m in params.second_test.methods]
    return [s for s in sources if not _covered(Path(s), deps)]


@pytest.mark.parametrize("params_file", ["params.yaml", "tests/params.tiny.yaml"])
def test_second_test_depends_on_the_source_of_each_of_its_methods(params_file: str) -> None:
    """The second_test stage is one stage over a list of methods, so dvc.yaml cannot take their
    sources from params (as predict@<method> does with ${item.source}): it lists them, and a
    learned method added to second_test.methods needs its checkpoint added there."""
    params = load_params(ROOT / params_file)
    missing = _missing_sources(params, _stages()["second_test"]["deps"])
    assert not missing, f"dvc.yaml stage 'second_test' must depend on {missing}"


def test_a_missing_checkpoint_dependency_is_found() -> None:
    raw = read_yaml(ROOT / "params.yaml")
    raw["second_test"]["methods"].append("transfer")
    deps = _stages()["second_test"]["deps"]
    assert "models/finetune/transfer.pt" not in deps
    assert _missing_sources(validate_params(raw), deps) == ["models/finetune/transfer.pt"]


def test_second_test_stages_read_the_params_predict_and_score_read() -> None:
    """The second test set is predicted and scored as the first: the same evaluate keys."""
    stages = _stages()
    predict = set(stages["predict_settings"]["params"])  # what predict@<method> reads
    assert predict <= set(stages["second_test"]["params"])
    assert "evaluate.methods" in stages["second_test"]["params"]  # every method's entry
    score = set(stages["score"]["params"]) - {"evaluate.methods"}
    assert score | {"second_test.methods"} == set(stages["second_test_score"]["params"])
    assert {"second_test", "synthesize.height", "synthesize.width"} <= set(
        stages["second_test"]["params"]
    )


def test_predict_reads_its_params_through_its_settings_file() -> None:
    """predict@<method> has no params of its own: it depends on the file predict_settings
    writes for it, and predict_settings depends on every key that file is made of (the
    protocol, the methods' entries, each registered pipeline's section of evaluate)."""
    from xspec.evaluation.settings import PROTOCOL
    from xspec.params import EvaluateParams
    from xspec.registration.interface import PIPELINES

    stages = _stages()
    predict = stages["predict"]
    assert "params" not in predict
    assert "results/settings/${key}.json" in predict["deps"]
    assert "--settings results/settings/${key}.json" in predict["cmd"]
    sections = EvaluateParams.model_fields
    pipelines = {f"evaluate.{name}" for name in PIPELINES.names() if name in sections}
    assert pipelines == {"evaluate.classical", "evaluate.weighted"}
    assert set(stages["predict_settings"]["params"]) == {
        *(f"evaluate.{k}" for k in PROTOCOL),
        "evaluate.methods",
        *pipelines,
    }
    assert stages["predict_settings"]["outs"] == ["results/settings"]
