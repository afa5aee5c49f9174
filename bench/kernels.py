"""Benchmark of the native kernels against the strongest alternative a user has, in the same run.

Usage: python bench/kernels.py [--only cheb,procrustes,adi] [--threads 1,2] [--json bench/results/kernels.json]

Each section lives in bench/kernels_<name>.py and exposes ``cases(threads: int, quick: bool) -> list[dict]``;
a row has kernel, case, ours_ms, ref, ref_ms, speedup (ref_ms / ours_ms), target, ok, and optionally
bound: the highest speedup over ref that this CPU's float32 multiply-add peak allows (cheb), and
dense_bound: the highest that the same dense products allow, timed alone (ours or torch.addmm, the faster;
cheb, 64 -> 64).
"""

from __future__ import annotations

import argparse
import importlib

from _timing import machine, print_table, write_json

import pymeshpose

SECTIONS = ("cheb", "procrustes", "adi")
COLUMNS = ["threads", "kernel", "case", "ours_ms", "ref", "ref_ms", "speedup", "target", "ok", "bound", "dense_bound"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default=",".join(SECTIONS), help="comma-separated sections")
    parser.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions and sizes (smoke run)")
    parser.add_argument("--json", default="bench/results/kernels.json", help="where to write the JSON")
    args = parser.parse_args(argv)
    sections = [s for s in args.only.split(",") if s]
    for s in sections:
        if s not in SECTIONS:
            parser.error(f"--only: expected a subset of {','.join(SECTIONS)}, got {s!r}")
    rows = []
    for threads in (int(t) for t in args.threads.split(",")):
        pymeshpose.set_num_threads(threads)
        for s in sections:
            module = importlib.import_module(f"kernels_{s}")
            for row in module.cases(threads, args.quick):
                rows.append({"threads": threads, **row})
    print_table(rows, COLUMNS)
    write_json(args.json, {"machine": machine(), "rows": rows})
    print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
