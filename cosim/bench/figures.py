"""The one figure type every benchmark reports through.

A figure is a measured value beside a baseline measured in the same run, their ratio, and where
the project sets a goal, the goal and whether it was met. In ``cosim bench --json`` output (and
the files under ``docs/results/`` that :mod:`cosim.bench.results` renders) it is the mapping
:meth:`Figure.to_dict` gives, with the keys :data:`FIGURE_KEYS`.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any


@dataclass(frozen=True)
class Figure:
    """One reported figure. ``ratio`` defaults to ``value / baseline`` when there is a baseline."""

    name: str
    value: float
    unit: str
    baseline: float | None
    baseline_name: str
    ratio: float | None = None
    goal: str | None = None
    met: bool | None = None

    def __post_init__(self) -> None:
        if self.ratio is None and self.baseline:
            object.__setattr__(self, "ratio", self.value / self.baseline)

    def to_dict(self) -> dict[str, Any]:
        """The figure as the JSON output holds it."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


FIGURE_KEYS = tuple(f.name for f in dataclasses.fields(Figure))
"""The keys of a figure in the JSON output, in order."""


def figure(
    name: str,
    value: float,
    unit: str,
    baseline: float | None,
    baseline_name: str,
    *,
    goal: str | None = None,
    met: bool | None = None,
    ratio: float | None = None,
) -> dict[str, Any]:
    """One reported figure as JSON: value beside its same-run baseline, the ratio, the goal and
    verdict (:class:`Figure`)."""
    return Figure(name, value, unit, baseline, baseline_name, ratio=ratio, goal=goal, met=met).to_dict()


def load_reference_module(path: str | Path, name: str, bench: str) -> ModuleType:
    """Import the file at ``path`` as module ``name``: the older implementation a bench times
    beside the current one (``--reference``); ValueError naming ``bench`` and the file."""
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ValueError(f"{bench}: cannot load a module from {path!r} (--reference)")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses resolve their module by name
    spec.loader.exec_module(mod)
    return mod


def time_interleaved(fns: dict[str, Callable[[], Any]], repeats: int, warmup: int) -> dict[str, dict]:
    """Median wall / CPU ms of each fn, timed round-robin so load changes hit every mode alike."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    wall: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            wall[k].append(time.perf_counter() - t0)
            cpu[k].append(time.process_time() - c0)
    return {
        k: {
            "median_ms": 1e3 * statistics.median(wall[k]),
            "min_ms": 1e3 * min(wall[k]),
            "cpu_ms": 1e3 * statistics.median(cpu[k]),
            "repeats": repeats,
        }
        for k in fns
    }
