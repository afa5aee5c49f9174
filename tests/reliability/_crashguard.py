"""Runs fuzz targets in a child interpreter, so that a crash of the native core fails one test.

The parent (the ``fuzz_group`` fixture of conftest.py) starts

    python _crashguard.py CASES_FILE GROUP EXAMPLES LOG_FILE

which loads CASES_FILE as a module, takes its ``TARGETS[GROUP]`` (a dict name ->
``case(data, rec)``) and runs each target for EXAMPLES hypothesis examples, derandomised (every
run draws the same cases). ``rec`` is the :class:`Recorder` a case logs its inputs and outcome to;
every case writes its inputs to LOG_FILE before the call, so the log of a crashed child ends
with the case that crashed it, and faulthandler prints that case's Python traceback to stderr.
The last stdout line is a JSON summary: {target: {outcome: count}}.

The child's address space is capped (``PYMESHPOSE_FUZZ_MEMORY_MB``, default 4096), so an
allocation that a huge input asks for fails with an error instead of pulling this machine into
the OOM killer. Under AddressSanitizer (``libasan`` in LD_PRELOAD) the cap is skipped, as ASan
maps terabytes of shadow memory; run with ``ASAN_OPTIONS=allocator_may_return_null=1`` then.
"""

from __future__ import annotations

import faulthandler
import importlib.util
import json
import os
import resource
import sys
import time
import warnings
from collections import Counter

SUMMARY = "FUZZ-SUMMARY "


class Recorder:
    """What a case reports: its inputs (to the log, flushed before the call) and how it ended."""

    def __init__(self, log):
        self._log = log
        self.target = ""
        self.index = 0
        self.counts: dict[str, Counter] = {}

    def begin(self, target: str) -> None:
        self.target = target
        self.index = sum(self.counts.setdefault(target, Counter()).values())
        self._log.write(f"--- {target} case {self.index}\n")

    def note(self, text: str) -> None:
        """Logs one line about the current case's inputs; flushed, so it survives a crash."""
        self._log.write(text + "\n")
        self._log.flush()

    def outcome(self, kind: str) -> None:
        """Counts the current case as ``kind`` (e.g. ``"ok"``, ``"ValueError"``)."""
        self.counts[self.target][kind] += 1


def _limit_memory() -> None:
    if "asan" in os.environ.get("LD_PRELOAD", ""):
        return
    limit = int(os.environ.get("PYMESHPOSE_FUZZ_MEMORY_MB", "4096")) << 20
    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (limit if hard == resource.RLIM_INFINITY else min(limit, hard), hard))


def _hypothesis_test(case, name: str, rec: Recorder, examples: int):
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
        print_blob=False,
    )
    @given(st.data())
    def run(data):
        rec.begin(name)
        case(data, rec)

    return run


def main(argv: list[str]) -> int:
    cases_file, group, examples, log_path = argv[1], argv[2], int(argv[3]), argv[4]
    faulthandler.enable()
    _limit_memory()
    # Broken inputs make torch and numpy warn (overflowing casts, unchecked sparse tensors): noise here.
    warnings.simplefilter("ignore")
    spec = importlib.util.spec_from_file_location("_fuzz_cases", cases_file)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    with open(log_path, "w", buffering=1) as log:
        rec = Recorder(log)
        for name, case in module.TARGETS[group].items():
            started = time.perf_counter()
            _hypothesis_test(case, name, rec, examples)()
            rec.note(
                f"=== {name}: {sum(rec.counts.get(name, Counter()).values())} cases in "
                f"{time.perf_counter() - started:.1f} s"
            )
    print(SUMMARY + json.dumps({k: dict(v) for k, v in rec.counts.items()}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
