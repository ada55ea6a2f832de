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
    with _local_worker_niceness(local):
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


# Ray's raylet starts its workers at niceness 15 (``RAY_worker_niceness``), so that on a cluster
# node the raylet and driver stay responsive. A private local instance's workers are this run's
# workers: at 15 any neighbour at the default priority takes nearly all the CPU from them (a
# two-core box with two busy neighbours ran a Ray sweep 7x slower than with none). They start at
# the default priority, as the local-worker path's processes do; a value the user set is kept.
WORKER_NICENESS_ENV = "RAY_worker_niceness"


@contextlib.contextmanager
def _local_worker_niceness(local: bool) -> Iterator[None]:
    """While a local instance starts: its raylet reads the workers' niceness from the environment."""
    if not local or WORKER_NICENESS_ENV in os.environ:
        yield
        return
    os.environ[WORKER_NICENESS_ENV] = "0"
    try:
        yield
    finally:
        os.environ.pop(WORKER_NICENESS_ENV, None)
