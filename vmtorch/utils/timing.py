"""Process settings for timing runs.

:func:`fix_heap_allocator` takes the C allocator's state out of a timing. glibc's ``malloc`` serves a large block
(above ``M_MMAP_THRESHOLD``) with a fresh ``mmap``, whose pages fault in again on every call (kernel time that
``time.thread_time`` counts), and it moves that threshold by itself with the process' history of frees (128 KiB up
to 32 MiB). So the same SIFT pass on the same 320x240 frame took 8 ms in one process and 24 ms in another, and
which one a run got depended on what the process had allocated before (session 8: full-image SIFT 15.3 ms per
stereo pair in one suite run, 27.5 ms in the next, the small attended crops unchanged). A fixed threshold above
every buffer of a pass keeps the buffers on the heap, reused from call to call, in every run.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger(__name__)

__all__ = ["fix_heap_allocator"]

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc <malloc.h> mallopt parameters


def fix_heap_allocator(mmap_threshold_mb: float = 64.0, trim_threshold_mb: float = 256.0) -> bool:
    """Fix glibc's ``M_MMAP_THRESHOLD`` (blocks below it come from the heap; setting it also switches off glibc's
    dynamic adjustment) and ``M_TRIM_THRESHOLD`` (free memory at the heap's top kept up to this) for the whole
    process. Call it once, before the timed work; the process then keeps up to ``trim_threshold_mb`` of freed memory.

    Returns:
        True if glibc accepted both settings; False (logged, nothing changed) on a C library without ``mallopt``
        (macOS, musl), where the timings keep that library's own behaviour.
    Raises:
        ValueError: a threshold that is not positive or not below 2048 MiB (mallopt takes a C int).
    """
    mm, tr = int(float(mmap_threshold_mb) * 2**20), int(float(trim_threshold_mb) * 2**20)
    if mm <= 0 or tr <= 0:
        raise ValueError(f"thresholds must be > 0 MiB, got mmap {mmap_threshold_mb}, trim {trim_threshold_mb}")
    if mm > 2**31 - 1 or tr > 2**31 - 1:  # mallopt takes a C int
        raise ValueError(f"thresholds must be below 2048 MiB (a C int), got mmap {mmap_threshold_mb}, trim {trim_threshold_mb}")
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        log.warning("no glibc mallopt (%s): the C allocator's mmap threshold is not fixed for this timing run", name)
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    ok = bool(mallopt(_M_MMAP_THRESHOLD, mm)) and bool(mallopt(_M_TRIM_THRESHOLD, tr))
    if not ok:
        log.warning("mallopt refused M_MMAP_THRESHOLD=%d / M_TRIM_THRESHOLD=%d: allocator not fixed", mm, tr)
    return ok
