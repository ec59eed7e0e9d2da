"""splatrig.allocator: freed memory is kept for reuse (the setting is process-wide, so each
check runs in a fresh interpreter)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from splatrig.allocator import keep_freed_memory

# Allocates and frees 200 MiB in 8 MiB blocks twice after a first round, and prints the page
# faults of the last two rounds: the memory the first round freed is either reused or
# handed back to the system and faulted in again.
PROBE = """
import resource, sys
import numpy as np
from splatrig.allocator import keep_freed_memory
applied = keep_freed_memory() if sys.argv[1] == "kept" else False
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
def rounds(n):
    for _ in range(n):
        blocks = [np.ones(8 << 20, np.uint8) for _ in range(25)]
        del blocks
rounds(1)
before = faults()
rounds(2)
print(applied, faults() - before)
"""


def probe(mode: str) -> tuple[bool, int]:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True)
    applied, faults = out.stdout.split()
    return applied == "True", int(faults)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_kept_memory_is_reused_without_page_faults() -> None:
    applied, kept = probe("kept")
    if not applied:
        pytest.skip("the C library is not glibc: keep_freed_memory() leaves its defaults")
    _, default = probe("default")
    pages = 2 * 200 * 2**20 // 4096  # what two rounds would fault in from scratch
    assert kept < 0.01 * pages, (kept, default)
    assert kept < default, (kept, default)


@pytest.mark.skipif(sys.platform.startswith("linux"), reason="the no-op path is off Linux")
def test_elsewhere_it_reports_that_nothing_changed() -> None:
    assert keep_freed_memory() is False
