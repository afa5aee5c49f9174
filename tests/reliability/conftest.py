"""Fixtures of the reliability tests: fuzz groups run in a child interpreter (see _crashguard.py)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

CRASHGUARD = Path(__file__).with_name("_crashguard.py")
SUMMARY = "FUZZ-SUMMARY "
#: hypothesis examples per fuzz target; raise it for a longer hunt (PYMESHPOSE_FUZZ_EXAMPLES=2000).
EXAMPLES = int(os.environ.get("PYMESHPOSE_FUZZ_EXAMPLES", "100"))

_counts: dict[str, dict[str, int]] = {}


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
            how = (f"killed by {signal.Signals(-proc.returncode).name}" if proc.returncode < 0
                   else f"exit status {proc.returncode}")
            pytest.fail(f"fuzz group {group!r}: child {how}\n{_last_case(log)}\n--- stderr (tail)\n"
                        f"{proc.stderr[-8000:]}\n--- stdout (tail)\n{proc.stdout[-2000:]}")
        line = next(ln for ln in reversed(proc.stdout.splitlines()) if ln.startswith(SUMMARY))
        counts = json.loads(line[len(SUMMARY):])
        _counts.update({f"{group}: {k}": v for k, v in counts.items()})
        return counts

    return run


def _last_case(log: Path) -> str:
    try:
        lines = log.read_text().splitlines()
    except OSError:
        return "(no case log)"
    start = max((i for i, ln in enumerate(lines) if ln.startswith("--- ")), default=0)
    return "--- the last case started:\n" + "\n".join(lines[start:start + 40])


def pytest_terminal_summary(terminalreporter):
    if not _counts:
        return
    terminalreporter.section("fuzzed cases per function (child interpreters)")
    for name, outcomes in sorted(_counts.items()):
        detail = ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items()))
        terminalreporter.write_line(f"{name:<45} {sum(outcomes.values()):>5}  ({detail})")
