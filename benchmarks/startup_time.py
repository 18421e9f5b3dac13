"""Start-up of every DVC stage, and a no-op ``dvc repro``, against the targets of issue #36.

    python benchmarks/startup_time.py [--project DIR] [--code DIR] [--repeats 5]
                                      [--stage NAME ...] [--no-dvc]

1. Each stage of ``dvc.yaml`` (one item of a ``foreach``: ``--item``), run as DVC runs it, with
   its own command line, in ``--project`` (a directory where the study is complete, so that
   its inputs exist): the wall time from before the process is spawned to the moment its first
   unit of work is called (imports, ``load_params`` and whatever the script does before), and
   to the return of ``load_params``. The work is never done: a hook in the child process, set
   before the script runs, replaces the work's function with one that notes the time and ends
   the process (``os._exit``), so nothing is written. The hook wraps ``__import__`` and replaces
   the function as soon as its module is imported, before the script's ``from ... import``
   binds it, so the script's imports happen in their own order. The work's functions
   (:data:`WORK`) are the library calls that each script makes after its set-up; for
   ``predict`` it is :func:`xspec.evaluation.predict.predict`, the loop over the pairs, so that
   building the method and its pipelines counts as start-up ("before the first pair").
   Median of ``--repeats`` runs, after one unmeasured run (a cold page cache is not the
   question). ``python -c pass`` gives the interpreter's floor.
2. ``dvc repro`` in ``--project`` when ``dvc status`` says it is up to date (else it is not run:
   it would do work): the time DVC itself needs to find that nothing changed (median of
   ``--repeats``, after ``dvc status``, which refreshes DVC's hash cache).

``--code`` is the source tree timed (default: this checkout): its ``stages/`` scripts run and
its ``xspec`` package is first on ``PYTHONPATH``, so a clone of another commit (``git archive``)
measures the code before a change on the same data. Targets: a stage's start-up <= 2 s, the
no-op ``dvc repro`` <= 3 s. Measures and prints; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
STARTUP_TARGET_S = 2.0
DVC_TARGET_S = 3.0

# Script -> (module, name): the call that starts the stage's work (see the docstring).
WORK = {
    "synthesize": ("xspec.data.generate", "generate_dataset"),
    "split": ("xspec.data.split", "build_split"),
    "pretrain": ("xspec.training.pretrain", "pretrain"),
    "finetune": ("xspec.training.finetune", "finetune"),
    "xfeat_packaged": ("xspec.model.xfeat", "XFeatBackbone"),
    "predict_settings": ("xspec.evaluation.settings", "write_settings"),
    "predict": ("xspec.evaluation.predict", "predict"),
    "score": ("xspec.evaluation.score", "score_file"),
    "second_test": ("xspec.data.generate", "generate_test_set"),
    "report": ("xspec.evaluation.results", "build_database"),
}
# The foreach item timed when --item does not name one (predict@xfeat_thermal: issue #36's).
DEFAULT_ITEMS = {"pretrain": "xfeat_thermal", "finetune": "xfeat_base", "predict": "xfeat_thermal"}

# Run in the child: the hook, then the stage script as __main__. argv: script, its arguments.
CHILD = r"""
import builtins, json, os, runpy, sys, time
t0 = float(os.environ["STARTUP_T0"])
out = os.environ["STARTUP_OUT"]
work_module, work_name = os.environ["STARTUP_WORK"].split(":")
times = {}

def reached(*args, **kwargs):
    times["work"] = time.monotonic() - t0
    with open(out, "w") as f:
        json.dump(times, f)
    os._exit(0)

def timed_load_params(load):
    def load_params(*args, **kwargs):
        params = load(*args, **kwargs)
        times["params"] = time.monotonic() - t0
        return params
    return load_params

pending = {work_module: (work_name, lambda old: reached), "xspec.params":
           ("load_params", timed_load_params)}
original = builtins.__import__

def hooked(*args, **kwargs):
    module = original(*args, **kwargs)
    for name in [n for n in pending if n in sys.modules]:
        attr, make = pending[name]
        if hasattr(sys.modules[name], attr):
            setattr(sys.modules[name], attr, make(getattr(sys.modules[name], attr)))
            del pending[name]
    return module

builtins.__import__ = hooked
sys.argv = sys.argv[1:]
sys.path[0] = os.path.dirname(os.path.abspath(sys.argv[0]))  # as `python script.py` has it
runpy.run_path(sys.argv[0], run_name="__main__")
sys.exit(f"{sys.argv[0]} ended without reaching {work_module}.{work_name}")
"""


def stage_commands(project: Path, items: dict[str, str]) -> dict[str, list[str]]:
    """{stage name: its command line}, from ``project``'s dvc.yaml and params.yaml (one item of
    each foreach, ``items`` or the first)."""
    stages = yaml.safe_load((project / "dvc.yaml").read_text())["stages"]
    params = yaml.safe_load((project / "params.yaml").read_text())
    commands = {}
    for name, spec in stages.items():
        if "foreach" not in spec:
            commands[name] = shlex.split(spec["cmd"])
            continue
        section = params
        for part in spec["foreach"].strip("${}").split("."):
            section = section[part]
        key = items.get(name, DEFAULT_ITEMS.get(name, next(iter(section))))
        item = section[key]

        def value(m: re.Match, key: str = key, item: dict = item) -> str:
            ref = m.group(1)
            return key if ref == "key" else str(item[ref.removeprefix("item.")])

        commands[f"{name}@{key}"] = shlex.split(re.sub(r"\$\{([^}]+)\}", value, spec["do"]["cmd"]))
    return commands


def time_stage(command: list[str], project: Path, code: Path) -> dict[str, float]:
    """Seconds from spawning ``command`` (``python stages/<script>.py ...``) to its first unit of
    work (``work``) and to the return of load_params (``params``), with the process's own
    wall time (``wall``, to its exit just after)."""
    script = Path(command[1])
    module, name = WORK[script.stem]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "times.json"
        path = os.pathsep.join([str(code), os.environ.get("PYTHONPATH", "")])
        env = {**os.environ, "STARTUP_OUT": str(out), "STARTUP_WORK": f"{module}:{name}"}
        env["PYTHONPATH"] = path
        args = [sys.executable, "-c", CHILD, str(code / script), *command[2:]]
        env["STARTUP_T0"] = repr(time.monotonic())
        start = time.monotonic()
        done = subprocess.run(args, cwd=project, env=env, capture_output=True, text=True)
        wall = time.monotonic() - start
        if done.returncode != 0 or not out.is_file():
            raise RuntimeError(f"{' '.join(command)}: rc {done.returncode}\n{done.stderr[-3000:]}")
        return {**json.loads(out.read_text()), "wall": wall}


def interpreter_floor(repeats: int) -> float:
    runs = []
    for _ in range(repeats + 1):
        start = time.monotonic()
        subprocess.run([sys.executable, "-c", "pass"], check=True)
        runs.append(time.monotonic() - start)
    return statistics.median(runs[1:])


def dvc(project: Path, *args: str) -> tuple[float, subprocess.CompletedProcess]:
    exe = Path(sys.executable).with_name("dvc")
    start = time.monotonic()
    done = subprocess.run([str(exe), *args], cwd=project, capture_output=True, text=True)
    return time.monotonic() - start, done


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--project", type=Path, default=ROOT, help="a complete study (its data)")
    parser.add_argument("--code", type=Path, default=ROOT, help="the source tree timed")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--stage", action="append", help="only these stages (repeatable)")
    parser.add_argument(
        "--item",
        action="append",
        default=[],
        metavar="STAGE=KEY",
        help="the foreach item timed (default: the first)",
    )
    parser.add_argument("--no-dvc", action="store_true", help="skip the dvc repro timing")
    args = parser.parse_args()
    project, code = args.project.resolve(), args.code.resolve()
    items = dict(i.split("=", 1) for i in args.item)
    commands = stage_commands(project, items)
    if args.stage:
        commands = {
            k: v for k, v in commands.items() if k in args.stage or k.split("@")[0] in args.stage
        }

    print(
        f"project {project}, code {code}, python {sys.version.split()[0]}, "
        f"{os.cpu_count()} CPUs, median of {args.repeats}"
    )
    print(f"interpreter floor (python -c pass): {interpreter_floor(args.repeats):.2f} s\n")
    print(f"{'stage':<28}{'load_params done s':>20}{'first work s':>14}{'process s':>11}")
    worst = ("", 0.0)
    for stage, command in commands.items():
        runs = [time_stage(command, project, code) for _ in range(args.repeats + 1)][1:]
        med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        params = f"{med['params']:.2f}" if "params" in med else "(none)"  # xfeat_packaged
        print(f"{stage:<28}{params:>20}{med['work']:>14.2f}{med['wall']:>11.2f}")
        worst = max(worst, (stage, med["work"]), key=lambda s: s[1])
    ok = "met" if worst[1] <= STARTUP_TARGET_S else "NOT met"
    print(
        f"\nverdict: stage start-up <= {STARTUP_TARGET_S:.0f} s: {ok} "
        f"(slowest: {worst[0]}, {worst[1]:.2f} s)"
    )

    if args.no_dvc:
        return
    seconds, status = dvc(project, "status")
    if status.returncode != 0 or "up to date" not in status.stdout:
        print(
            f"\nno-op dvc repro: not timed, {project} is not up to date:\n{status.stdout[-2000:]}"
        )
        return
    print(f"\ndvc status (up to date): {seconds:.2f} s")
    runs = []
    for _ in range(args.repeats):
        seconds, done = dvc(project, "repro")
        if done.returncode != 0 or "Running stage" in done.stdout:
            print(f"dvc repro was not a no-op:\n{done.stdout[-2000:]}{done.stderr[-2000:]}")
            return
        runs.append(seconds)
    med = statistics.median(runs)
    version = dvc(project, "--version")[1].stdout.strip()
    print(
        f"no-op dvc repro (dvc {version}): median {med:.2f} s, runs "
        f"{', '.join(f'{s:.2f}' for s in runs)}"
    )
    ok = "met" if med <= DVC_TARGET_S else "NOT met"
    print(f"verdict: no-op dvc repro <= {DVC_TARGET_S:.0f} s: {ok}")


if __name__ == "__main__":
    main()
