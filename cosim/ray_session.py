"""One way to join (or start) the Ray instance that dataset generation and episode runs use."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from typing import Any


@contextlib.contextmanager
def ray_session(address: str, workers: int, what: str) -> Iterator[Any]:
    """Yield the ``ray`` module joined to ``address``; ``"local"`` starts a private single-machine
    instance with ``workers`` CPUs (tests, one box), shut down on exit if this call started it.
    ``what`` names the caller in the error for a missing ``ray`` package (a ValueError: bad input)."""
    try:
        import ray
    except ImportError as err:
        raise ValueError(f"{what}: --ray needs the optional 'ray' package (pip install 'ray>=2.9')") from err
    local = address == "local"
    started = not ray.is_initialized()
    ray.init(
        address=None if local else address,
        num_cpus=workers if local else None,
        ignore_reinit_error=True,
        runtime_env={"env_vars": {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}},
    )
    try:
        yield ray
    finally:
        if started and local:
            ray.shutdown()
