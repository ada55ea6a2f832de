"""``cosim bench dataset``: dataset generation throughput and the 10,000-sample projection.

The measurement itself is :func:`cosim.bench_dataset.bench_dataset` (it moves into this package
later); this module reports it through :func:`cosim.bench.figures.figure`.
"""

from __future__ import annotations

import os
from typing import Any

from cosim.bench.figures import figure


def section(quick: bool = False) -> dict[str, Any]:
    try:
        from cosim.bench_dataset import bench_dataset
    except ImportError as err:
        return {"figures": [], "skipped": f"cosim.bench_dataset is not available ({err})"}
    workers = min(2, os.cpu_count() or 1)
    res = bench_dataset(2 if quick else 8, 8 if quick else 200, workers=workers)
    figures = [
        figure(
            "dataset_samples_per_min_1_worker",
            res["samples_per_min_1_worker"],
            "samples/min",
            res["baseline_sensors_samples_per_min_1_worker"],
            "the same samples with the full-sensor expert (EKF + MID-360), one worker, same run",
            ratio=res["ratio_privileged_over_sensors"],
        ),
        figure(
            f"dataset_samples_per_min_{workers}_workers",
            res["samples_per_min_workers"],
            "samples/min",
            res["samples_per_min_1_worker"],
            f"one worker in this process (timing wrappers on), same run; {res['samples_workers']} "
            "samples on the workers, start-up and tail included",
        ),
        figure(
            "dataset_projection_10k_on_2_cores",
            res["projection_10k_on_2_cores_h"],
            "h",
            None,
            f"none (projection from the {workers} workers' measured wall time)",
            goal=f"<= {res['goal_h']} h",
            met=res["meets_goal"],
        ),
    ]
    return {"figures": figures, "detail": res}
