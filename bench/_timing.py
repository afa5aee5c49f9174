"""Timing and reporting shared by the benchmark scripts (not part of the installed package)."""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from typing import Callable, Iterable, Sequence


def median_ms(fn: Callable[[], object], repeat: int = 20, warmup: int = 3, min_time_s: float = 0.0) -> float:
    """Median wall time of ``fn()`` in milliseconds over ``repeat`` runs after ``warmup`` runs.

    With ``min_time_s`` > 0 it keeps running past ``repeat`` until that much time was spent.
    """
    for _ in range(warmup):
        fn()
    times = []
    start = time.perf_counter()
    while len(times) < repeat or time.perf_counter() - start < min_time_s:
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def medians_ms(fns: Sequence[Callable[[], object]], repeat: int = 20, warmup: int = 3) -> list[float]:
    """Median wall time of each ``fns[i]()`` in milliseconds, the functions called in turn
    (a, b, a, b, ...) ``repeat`` times each after ``warmup`` rounds.

    For an A/B comparison: this machine's speed drifts by up to ~10% over minutes, and timing one
    side's runs after the other's lets that drift into the ratio; in turn, it affects both alike.
    """
    for _ in range(warmup):
        for fn in fns:
            fn()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeat):
        for fn, t in zip(fns, times):
            t0 = time.perf_counter()
            fn()
            t.append((time.perf_counter() - t0) * 1e3)
    return [statistics.median(t) for t in times]


def machine() -> dict:
    import torch

    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch.__version__,
    }


def print_table(rows: Iterable[dict], columns: list[str]) -> None:
    """Prints rows (dicts) as a fixed-width table of the given columns."""
    rows = list(rows)

    def cell(v):
        if isinstance(v, float):
            return f"{v:.3f}" if abs(v) < 100 else f"{v:.1f}"
        return "" if v is None else str(v)

    widths = [max(len(c), *(len(cell(r.get(c))) for r in rows)) if rows else len(c) for c in columns]
    print("  ".join(c.ljust(w) for c, w in zip(columns, widths)))
    print("  ".join("-" * w for w in widths))
    for r in rows:
        print("  ".join(cell(r.get(c)).ljust(w) for c, w in zip(columns, widths)))


def write_json(path: str | os.PathLike, payload: dict) -> None:
    """Writes ``payload`` as JSON atomically (:func:`pymeshpose._io.atomic_write_text`)."""
    from pymeshpose._io import atomic_write_text

    atomic_write_text(path, json.dumps(payload, indent=1))


def row(kernel: str, case: str, ours_ms: float, ref: str, ref_ms: float | None, target: float | None) -> dict:
    """One comparison row; ``target`` is the minimum speedup asked for (None: reported only)."""
    speedup = None if ref_ms is None else ref_ms / ours_ms
    ok = None if target is None or speedup is None else bool(speedup >= target)
    return {
        "kernel": kernel,
        "case": case,
        "ours_ms": ours_ms,
        "ref": ref,
        "ref_ms": ref_ms,
        "speedup": speedup,
        "target": target,
        "ok": ok,
    }
