"""``cosim bench``: performance figures, each beside a baseline measured in the same run.

Absolute numbers depend on the machine and on what else runs on it (the development box has
2 shared cores), so every figure comes with a baseline measured in the same call and the
ratio between them; where the project sets a goal, the goal and whether it was met are given.

Every benchmark is a module of this package with a ``section(quick) -> {"figures", "detail"}``
function, and every figure is a :class:`cosim.bench.figures.Figure` (as JSON: :func:`figure`)::

    {"name", "value", "unit", "baseline", "baseline_name", "ratio", "goal", "met"}

=============  ==========================  =================================================
section        module                      what
=============  ==========================  =================================================
transport      :mod:`cosim.bench.transport`  message layer vs raw Zenoh; lockstep tick rate
world          :mod:`cosim.bench.world`      ``World.step`` vs bare ``mj_step``
sensors        :mod:`cosim.bench.sensors`    D455 and MID-360 frames vs the bare MuJoCo calls
policy         :mod:`cosim.bench.policy`     DVDP variants' latency vs the bare DLA-34 trunk
controller     :mod:`cosim.bench.control`    DWA cycle and EKF step vs bare numpy
dataset        :mod:`cosim.bench.dataset`    generation throughput, privileged vs full-sensor expert
train          :mod:`cosim.bench.train`      a training step from the render cache vs the bare step
run            :mod:`cosim.bench.run`        one nominal episode as processes, recorder on/off
=============  ==========================  =================================================

``soak`` and ``chaos`` (:mod:`cosim.bench.soak`) are long runs of their own, outside ``all``;
:mod:`cosim.bench.results` renders ``cosim bench --json`` output into ``docs/results.md``.
Section modules are imported when their section runs, so ``cosim bench world`` needs no torch.
"""

from __future__ import annotations

import importlib
import logging
import os
import time
from typing import Any, NamedTuple

from cosim.bench.figures import FIGURE_KEYS, Figure, figure

log = logging.getLogger(__name__)

__all__ = ["FIGURE_KEYS", "SECTIONS", "WHATS", "Figure", "figure", "run_bench"]


class Section(NamedTuple):
    module: str
    """The module whose ``section(quick)`` runs it."""
    env: dict[str, str] = {}
    """Environment defaults set before the module is imported (``MUJOCO_GL`` for rendering)."""


SECTIONS: dict[str, Section] = {
    "transport": Section("cosim.bench.transport"),
    "world": Section("cosim.bench.world"),
    "sensors": Section("cosim.bench.sensors", {"MUJOCO_GL": "egl"}),
    "policy": Section("cosim.bench.policy"),
    "controller": Section("cosim.bench.control"),
    "dataset": Section("cosim.bench.dataset"),
    "train": Section("cosim.bench.train"),
    "run": Section("cosim.bench.run"),
}
WHATS = tuple(SECTIONS)


def run_section(name: str, quick: bool = False) -> dict[str, Any]:
    """One section's ``{"figures": [...], "detail": ...}``."""
    spec = SECTIONS[name]
    for key, value in spec.env.items():
        os.environ.setdefault(key, value)
    return importlib.import_module(spec.module).section(quick)


def run_bench(what: str, quick: bool = False) -> dict[str, Any]:
    """Runs one section (or ``all``); a failing section is reported with its error, not raised,
    so ``all`` still gives every other figure."""
    if what != "all" and what not in SECTIONS:
        raise ValueError(f"cosim bench: WHAT must be all or one of {', '.join(SECTIONS)}, got {what!r}")
    names = list(SECTIONS) if what == "all" else [what]
    out: dict[str, Any] = {"quick": quick, "cpu_count": os.cpu_count(), "sections": {}}
    for name in names:
        t0 = time.perf_counter()
        log.info("bench %s ...", name)
        try:
            res = run_section(name, quick)
        except Exception as err:  # one broken section must not hide the others
            if what != "all":
                raise
            log.exception("bench %s failed", name)
            res = {"figures": [], "error": f"{type(err).__name__}: {err}"}
        res["bench_wall_s"] = time.perf_counter() - t0
        out["sections"][name] = res
    return out
