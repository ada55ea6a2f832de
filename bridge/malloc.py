"""glibc allocator settings for the long-running simulation processes.

glibc's default mmap threshold is dynamic: each time a block above it is freed, the threshold
rises to that block's size (up to 32 MiB), and the heap top is given back to the OS whenever more
than twice the threshold is free there. For this workload that costs twice (measured on the
2-core development box):

- Memory grows with every scene. An episode compiles its scene model three times (world, camera,
  LiDAR), each with textures of several MiB; once the threshold has risen above them, they are cut
  from the heap between long-lived blocks and fragment it. A dataset worker grew 527 -> 901 MB over
  16 episodes (+23 MB each, no Python objects left behind); with the settings below, 505 -> 581 MB.
  A 10,000-sample run is 5,000 episodes per worker.
- Large numpy temporaries are faulted in again and again: the DWA's (samples x poses x path points)
  arrays (~0.7 MB each cycle) come from the heap top, which the default keeps trimming. Keeping up
  to :data:`TRIM_THRESHOLD_BYTES` free at the top, a DWA cycle is 8-13 % faster
  (``python -m cosim.bench.control``).

So blocks of :data:`MMAP_THRESHOLD_BYTES` and more are always mapped (and unmapped when freed),
and the heap top is trimmed only above :data:`TRIM_THRESHOLD_BYTES`. Applied at the start of every
node process, dataset worker and ``cosim`` command. A user's own ``MALLOC_MMAP_THRESHOLD_`` /
``MALLOC_TRIM_THRESHOLD_`` (glibc's environment tunables) win: nothing is changed then.
"""

from __future__ import annotations

import ctypes
import logging
import os

log = logging.getLogger(__name__)

MMAP_THRESHOLD_BYTES = 4 * 1024 * 1024
TRIM_THRESHOLD_BYTES = 64 * 1024 * 1024
_M_TRIM_THRESHOLD = -1  # <malloc.h>
_M_MMAP_THRESHOLD = -3
_USER_TUNABLES = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "GLIBC_TUNABLES")

_applied: bool | None = None


def tune_malloc(
    mmap_threshold: int = MMAP_THRESHOLD_BYTES, trim_threshold: int = TRIM_THRESHOLD_BYTES
) -> bool:
    """Fix glibc's mmap and trim thresholds for this process; True if they are set.

    False (nothing changed) where the C library has no ``mallopt`` (not glibc) or where the user
    tunes the allocator through the environment. Safe to call more than once.
    """
    global _applied
    if _applied is not None:
        return _applied
    if any(os.environ.get(k) for k in _USER_TUNABLES):
        _applied = False
        return False
    try:  # glibc's soname; find_library would run ldconfig in a subprocess at every start-up
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        _applied = False
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    mapped = mallopt(_M_MMAP_THRESHOLD, int(mmap_threshold)) == 1
    _applied = mapped and mallopt(_M_TRIM_THRESHOLD, int(trim_threshold)) == 1
    if not _applied:
        log.debug("mallopt refused the thresholds; glibc defaults stay")
    return _applied
