"""Fixtures of the reliability tests: fuzz groups in a child interpreter (see _crashguard.py), and a
tiny synthetic dataset with a trained run for the tests of faults and bad checkpoints."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

CRASHGUARD = Path(__file__).with_name("_crashguard.py")
SUMMARY = "FUZZ-SUMMARY "
#: hypothesis examples per fuzz target; raise it for a longer hunt (PYMESHPOSE_FUZZ_EXAMPLES=2000).
EXAMPLES = int(os.environ.get("PYMESHPOSE_FUZZ_EXAMPLES", "100"))

_counts: dict[str, dict[str, int]] = {}
_report: list[str] = []


@pytest.fixture
def fuzz_group(tmp_path):
    """``fuzz_group(cases_file, group)`` runs ``TARGETS[group]`` of ``cases_file`` in a child.

    Returns {target: {outcome: count}}; fails the test, naming the case, when the child crashes,
    hangs or a case fails.
    """

    def run(cases_file, group: str, examples: int = EXAMPLES, timeout: float = 600) -> dict[str, dict[str, int]]:
        log = tmp_path / f"{group}.log"
        cmd = [sys.executable, str(CRASHGUARD), str(cases_file), group, str(examples), str(log)]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
        except subprocess.TimeoutExpired:
            pytest.fail(f"fuzz group {group!r}: no result after {timeout:.0f} s\n{_last_case(log)}")
        if proc.returncode != 0:
            how = (
                f"killed by {signal.Signals(-proc.returncode).name}"
                if proc.returncode < 0
                else f"exit status {proc.returncode}"
            )
            pytest.fail(
                f"fuzz group {group!r}: child {how}\n{_last_case(log)}\n--- stderr (tail)\n"
                f"{proc.stderr[-8000:]}\n--- stdout (tail)\n{proc.stdout[-2000:]}"
            )
        line = next(ln for ln in reversed(proc.stdout.splitlines()) if ln.startswith(SUMMARY))
        counts = json.loads(line[len(SUMMARY) :])
        _counts.update({f"{group}: {k}": v for k, v in counts.items()})
        return counts

    return run


def _last_case(log: Path) -> str:
    try:
        lines = log.read_text().splitlines()
    except OSError:
        return "(no case log)"
    start = max((i for i, ln in enumerate(lines) if ln.startswith("--- ")), default=0)
    return "--- the last case started:\n" + "\n".join(lines[start : start + 40])


def pytest_terminal_summary(terminalreporter):
    if _counts:
        terminalreporter.section("fuzzed cases per function (child interpreters)")
        for name, outcomes in sorted(_counts.items()):
            detail = ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items()))
            terminalreporter.write_line(f"{name:<45} {sum(outcomes.values()):>5}  ({detail})")
    if _report:
        terminalreporter.section("reliability numbers")
        for line in _report:
            terminalreporter.write_line(line)


# ---------------------------------------------------------------- a tiny dataset and training run

OBJ_ID = 1
SYNTH_IMAGES = 8
#: ``pymeshpose train`` options of the tiny run (after --bop-root and --out): 3 epochs of 3 steps,
#: last.pt written after every step, so that a kill at a random moment often lands in a write.
TRAIN_OPTIONS = [
    "--dataset",
    "lmo",
    "--obj",
    str(OBJ_ID),
    "--roi-size",
    "32",
    "--mesh-vertices",
    "60",
    "--mesh-levels",
    "2",
    "--batch-size",
    "2",
    "--val-fraction",
    "0.25",
    "--epochs",
    "3",
    "--checkpoint-every",
    "1",
    "--seed",
    "5",
    "--threads",
    "1",
    "--no-progress",
]


@dataclass(frozen=True)
class TinyRun:
    """A synthetic LM-O split of one object and an uninterrupted ``pymeshpose train`` run on it."""

    bop_root: Path  # holds lmo/{models, train_synth}
    models: Path
    run: Path  # last.pt, best.pt, config.json, log.*
    cache: Path  # PYMESHPOSE_CACHE_DIR of every child (mesh hierarchies)
    scratch: Path  # working folder of the children
    obj_id: int
    synth_seconds: float
    train_seconds: float

    def synth_args(self, out: Path, num_images: int = SYNTH_IMAGES) -> list[str]:
        return [
            "synth",
            "--bop-root",
            str(self.bop_root.parent / "source"),
            "--dataset",
            "lmo",
            "--obj",
            str(self.obj_id),
            "--out",
            str(out),
            "--num-images",
            str(num_images),
            "--seed",
            "3",
            "--workers",
            "1",
            "--no-progress",
        ]

    def train_args(self, out: Path) -> list[str]:
        return ["train", "--bop-root", str(self.bop_root), "--out", str(out), *TRAIN_OPTIONS]

    def command(self, *args: str) -> list[str]:
        """The ``pymeshpose`` command line, run by this interpreter (children start in ``scratch``, so
        they import the installed package, not a source tree in the working directory)."""
        return [sys.executable, "-m", "pymeshpose.cli.main", *args]

    def env(self) -> dict[str, str]:
        env = {**os.environ, "PYMESHPOSE_CACHE_DIR": str(self.cache)}
        if env.get("PYTHONPATH"):  # relative entries would resolve against the children's folder
            env["PYTHONPATH"] = os.pathsep.join(str(Path(p).resolve()) for p in env["PYTHONPATH"].split(os.pathsep))
        return env

    def start(self, *args: str) -> subprocess.Popen:
        """Starts ``pymeshpose ARGS`` in a session of its own (a kill of the group reaches its workers)."""
        return subprocess.Popen(
            self.command(*args),
            cwd=self.scratch,
            env=self.env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )

    def check_run(self, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
        """Runs ``pymeshpose ARGS`` to completion; fails the test on a non-zero exit."""
        proc = subprocess.run(
            self.command(*args),
            cwd=self.scratch,
            env=self.env(),
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )
        assert proc.returncode == 0, f"pymeshpose {' '.join(args)} failed ({proc.returncode}):\n{proc.stderr[-4000:]}"
        return proc


@pytest.fixture(scope="session")
def tiny_run(shared_data, tmp_path_factory) -> TinyRun:
    base = tmp_path_factory.mktemp("tiny")
    # the source dataset without its 50 test images: synth copies what it needs from it
    source = base / "source" / "lmo"
    source.mkdir(parents=True)
    for name in ("camera.json", "models", "models_eval"):
        if (shared_data / "lmo" / name).exists():
            os.symlink(shared_data / "lmo" / name, source / name)
    run = TinyRun(
        bop_root=base / "bop",
        models=base / "bop" / "lmo" / "models",
        run=base / "run",
        cache=base / "cache",
        scratch=base,
        obj_id=OBJ_ID,
        synth_seconds=0.0,
        train_seconds=0.0,
    )
    started = time.perf_counter()
    run.check_run(*run.synth_args(run.bop_root))
    synth_seconds = time.perf_counter() - started
    started = time.perf_counter()
    run.check_run(*run.train_args(run.run))
    return TinyRun(**{**run.__dict__, "synth_seconds": synth_seconds, "train_seconds": time.perf_counter() - started})


# ---------------------------------------------------------------- a small call of every kernel


def _load_workload():
    spec = importlib.util.spec_from_file_location("_reliability_workload", Path(__file__).with_name("_workload.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def workload_module():
    """tests/reliability/_workload.py: ``kernel_workload(seed)`` and ``same(a, b)``."""
    return _load_workload()


@pytest.fixture
def report():
    """``report(line)``: a line for the "reliability numbers" section of the test summary."""
    return _report.append
