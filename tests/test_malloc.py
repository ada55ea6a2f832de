"""bridge.malloc: fixed glibc thresholds, so big blocks go back to the OS instead of fragmenting the heap.

Each case runs in a fresh interpreter (allocator settings are per process and cannot be undone).
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

import pytest

pytestmark = [
    pytest.mark.process,  # fresh interpreters
    pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc allocator settings"),
]

# After a 16 MiB block has been freed, glibc's default serves an 8 MiB block from the heap and
# keeps it when freed (the trim threshold has risen to 32 MiB); tuned, it is mapped and unmapped.
_SCRIPT = r"""
import json, os, sys
import numpy as np
from bridge.malloc import tune_malloc

tuned = tune_malloc() if sys.argv[1] == "tune" else None

def rss():
    return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

big = np.ones(16 << 20, np.uint8)
del big
keep = [np.ones(64, np.uint8) for _ in range(2000)]  # long-lived small blocks after it
block = np.ones(8 << 20, np.uint8)
before = rss()
del block
print(json.dumps({"tuned": tuned, "returned": before - rss()}))
"""


def _run(mode: str, **env: str) -> dict:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_") and k != "GLIBC_TUNABLES"}
    out = subprocess.run(
        [sys.executable, "-c", _SCRIPT, mode],
        env={**clean, **env},
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return json.loads(out.stdout)


def test_tuned_process_returns_a_freed_8_mib_block_that_the_default_keeps():
    default = _run("default")
    tuned = _run("tune")
    assert tuned["tuned"] is True
    assert tuned["returned"] >= 7 << 20, tuned
    # the behaviour the tuning exists for: the default holds on to the block
    assert default["returned"] < 1 << 20, default


def test_the_users_own_allocator_tunables_win():
    res = _run("tune", MALLOC_MMAP_THRESHOLD_=str(64 << 20))
    assert res["tuned"] is False
    assert res["returned"] < 1 << 20, res  # 8 MiB is below the user's 64 MiB: heap, kept
