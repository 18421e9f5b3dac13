"""Every DVC stage lists the library modules its script imports (the import closure inside
xspec/), so a change to any of them reruns the stage."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import yaml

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
