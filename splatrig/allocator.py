"""The C allocator's settings for CPU work: keep freed memory for reuse.

By default glibc's malloc returns a large freed block to the operating system (an ``mmap``
block, or the top of the heap beyond its trim threshold), so the next tensor of that size
arrives as fresh pages that the kernel zeroes on first touch. CPU rigging allocates and
frees gigabytes of such tensors: about 750,000 page faults for the bundled 70k-splat
character, a seventh of its rig time on the 2-core machine. Keeping the memory instead
takes that rig from about 4.1 to 3.5 s (model card, session 41).

The setting is process-wide, so the library never applies it on its own: the ``splatrig``
command line does, and a Python user may call :func:`keep_freed_memory` once at start-up.
"""

from __future__ import annotations

import ctypes
import sys

#: ``mallopt`` parameters (glibc's ``malloc.h``).
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3

#: Blocks up to this size come from the heap, not from ``mmap``: glibc's largest accepted
#: value on 64-bit systems (its own dynamic threshold stops there too).
MMAP_THRESHOLD = 32 * 2**20
#: Free memory at the heap's top is returned to the system only beyond this.
TRIM_THRESHOLD = 2**30
#: Extra memory requested whenever the heap grows, so that it grows rarely.
TOP_PAD = 256 * 2**20


def keep_freed_memory() -> bool:
    """Have glibc's malloc keep freed blocks (up to ``MMAP_THRESHOLD`` each, up to
    ``TRIM_THRESHOLD`` in all) for reuse, for the rest of the process.

    Returns whether the settings took effect: False off Linux or where the C library is not
    glibc (no ``libc.so.6`` or no ``mallopt``), which then keeps its defaults.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    settings = {_M_MMAP_THRESHOLD: MMAP_THRESHOLD, _M_TRIM_THRESHOLD: TRIM_THRESHOLD, _M_TOP_PAD: TOP_PAD}
    # A list, not a generator: every setting is tried even where an earlier one is refused.
    return all([mallopt(param, value) == 1 for param, value in settings.items()])
