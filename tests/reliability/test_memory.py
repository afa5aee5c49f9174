"""Memory: no growth of the resident set over 10,000 repeated kernel calls (a leak check).

The calls cycle through every public function that reaches the C++ core (forward and backward,
tests/reliability/_workload.py). After a warm-up (allocator pools, torch's caches, the renderer's
per-thread scratch buffers reach their size) the resident set may not grow by more than 20 MB:
a leak of even one small buffer per call would exceed that (10,000 x 2 KB = 20 MB). The growth
is printed in the test summary; bench/memory.py measures it per kernel.
"""

from __future__ import annotations

import gc
import os
from pathlib import Path

import pytest

import pymeshpose

CALLS = 10_000
BOUND_MB = 20.0
STATM = Path("/proc/self/statm")


def rss_bytes() -> int:
    """The resident set size of this process (Linux: /proc/self/statm)."""
    return int(STATM.read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE")


@pytest.mark.slow
@pytest.mark.skipif(not STATM.exists(), reason="needs /proc/self/statm (Linux)")
def test_no_memory_growth_over_10000_kernel_calls(workload_module, report):
    calls = list(workload_module.kernel_workload(0).values())
    threads = pymeshpose.get_num_threads()
    # one thread: the check is about allocations, and OpenMP teams that wait for a time slice on a
    # busy machine would only make it slow
    pymeshpose.set_num_threads(1)
    try:
        for _ in range(5):
            for call in calls:
                call()
        gc.collect()
        before = rss_bytes()
        for i in range(CALLS):
            calls[i % len(calls)]()
        gc.collect()
        growth = (rss_bytes() - before) / 2**20
    finally:
        pymeshpose.set_num_threads(threads)
    report(
        f"RSS growth over {CALLS} calls of {len(calls)} kernels: {growth:+.2f} MB (bound {BOUND_MB:g} MB, "
        f"resident {before / 2**20:.0f} MB after warm-up)"
    )
    assert growth < BOUND_MB, f"resident set grew by {growth:.1f} MB over {CALLS} kernel calls"
