"""Memory growth of every kernel over many calls (a leak measurement, not a timing).

Usage: python bench/memory.py [--calls 10000] [--threads 1] [--json bench/results/memory.json]

For each call of tests/reliability/_workload.py (every public function that reaches the C++ core,
forward and backward; the leak test uses the same workload): ``--warmup`` calls, then the resident
set (/proc/self/statm, Linux) before and after ``--calls`` calls. Reports the growth in KB and in
bytes per call; a leak of one small buffer per call shows as a steady bytes-per-call figure.
"""

from __future__ import annotations

import argparse
import gc
import importlib.util
import os
import time
from pathlib import Path

from _timing import machine, print_table, write_json

import pymeshpose

WORKLOAD = Path(__file__).resolve().parents[1] / "tests" / "reliability" / "_workload.py"
COLUMNS = ["kernel", "calls", "ms_per_call", "rss_before_mb", "growth_kb", "bytes_per_call"]


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=10_000, help="measured calls per kernel")
    parser.add_argument("--warmup", type=int, default=200, help="calls per kernel before measuring")
    parser.add_argument("--threads", type=int, default=1, help="native-core and torch threads")
    parser.add_argument("--only", default="", help="comma-separated kernel names (default: all)")
    parser.add_argument("--json", default="bench/results/memory.json", help="where to write the JSON")
    args = parser.parse_args(argv)
    spec = importlib.util.spec_from_file_location("_reliability_workload", WORKLOAD)
    workload = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(workload)
    pymeshpose.set_num_threads(args.threads)
    calls = workload.kernel_workload(0)
    names = [n for n in args.only.split(",") if n] or list(calls)
    rows = []
    for name in names:
        call = calls[name]
        for _ in range(args.warmup):
            call()
        gc.collect()
        before = rss_bytes()
        start = time.perf_counter()
        for _ in range(args.calls):
            call()
        seconds = time.perf_counter() - start
        gc.collect()
        growth = rss_bytes() - before
        rows.append(
            {
                "kernel": name,
                "calls": args.calls,
                "ms_per_call": 1e3 * seconds / args.calls,
                "rss_before_mb": before / 2**20,
                "growth_kb": growth / 1024,
                "bytes_per_call": growth / args.calls,
            }
        )
    print_table(rows, COLUMNS)
    write_json(args.json, {"machine": machine(), "threads": args.threads, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
