"""``cosim bench dataset``: samples per minute of expert-rollout generation and where the time goes.

Runs ``samples`` dataset samples (one expert episode each, in-process, one core) and splits the
wall time by wrapping the steps of the node classes for the duration of the bench:

- ``physics``: ``World.step`` (MuJoCo); ``world_publish``: the rest of the world node's step
  (render state, odometry, ground truth messages: CDR encoding);
- ``rendering``: the camera node's steps (D455 colour + aligned depth, until the start frame);
- ``lidar``: the LiDAR node (MID-360 ray casting and its IMU);
- ``dwa``: ``DockingStateMachine.update`` (DWA velocity search); ``controller_other``: EKF fusion,
  point-cloud filtering and messages of the controller node; ``policy``: the expert (VPG) node;
- ``writing``: sample building, encoding (PNG) and atomic shard writes;
- ``other``: scene builds, barrier and bus overhead, everything not listed.

Baselines, same run, same episodes: (1) the bare expert rollout, world + policy + controller on
the in-memory bus without camera and LiDAR nodes (the controller then has no gyro and no
obstacles, so its episodes end differently: compare wall time per simulated second); (2) the
expert rollout with the LiDAR node but no camera (``run_in_process(with_camera=False)``), i.e.
the closed loop itself, so ``ratio_generate_over_no_camera`` is the cost of making samples.
Episodes are kept whatever the expert's outcome
(``require_success=False``) so the cost per episode is measured; the measured success rate turns
it into accepted samples per minute. The projection for the paper's 10,000 samples assumes
linear scaling over processes (independent episodes, no shared state beyond the output folder).
"""

from __future__ import annotations

import contextlib
import logging
import tempfile
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

GOAL_SAMPLES = 10_000
GOAL_HOURS = 2.0
GOAL_CORES = 2


@contextlib.contextmanager
def _timed(patches: list[tuple[type, str, str]], acc: dict[str, float]) -> Iterator[None]:
    """Temporarily wrap ``cls.name`` so each call adds its wall time to ``acc[label]``."""
    saved = []
    for cls, name, label in patches:
        orig = getattr(cls, name)
        saved.append((cls, name, orig))

        def wrapper(*a: Any, _orig=orig, _label=label, **k: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return _orig(*a, **k)
            finally:
                acc[_label] += time.perf_counter() - t0

        setattr(cls, name, wrapper)
    try:
        yield
    finally:
        for cls, name, orig in reversed(saved):
            setattr(cls, name, orig)


def _bare_rollout(plan: Any, s: Any) -> dict[str, Any]:
    """World + expert policy + controller only (no camera, no LiDAR), as run_in_process builds them."""
    from bridge.node import NodeRuntime
    from bridge.transport import LocalBus
    from cosim.clock import LocalBarrier, LockstepMaster
    from cosim.runner import GraphSpec
    from cosim.world_process import TICK_DT_S, EpisodeSpec, WorldNode
    from policies.nodes import ControllerNode, PolicyNode

    sc = plan.scenario(s)
    params = GraphSpec(sc, "expert").node_params()
    world = WorldNode([EpisodeSpec.from_scenario(sc, 0)], faults=sc.faults)
    bus = LocalBus()
    ns = sc.robot.namespace
    parts = [PolicyNode(**params["policy"]), ControllerNode(**params["controller"])]
    master_rt = NodeRuntime(world, bus.transport(), namespace=ns, seed=sc.seed)
    rts = [NodeRuntime(n, bus.transport(), namespace=ns, seed=sc.seed) for n in parts]
    master = LockstepMaster(master_rt, LocalBarrier(rts), TICK_DT_S)
    try:
        while not world.finished:
            master.step()
    finally:
        for rt in [master_rt, *rts]:
            rt.shutdown()
    return world.results[0]


def bench_dataset(samples: int = 4, seed: int = 0, **settings: Any) -> dict[str, Any]:
    """Samples/min on this machine (one worker), the time split, the bare-rollout baseline, the projection.

    ``settings`` are :class:`cosim.dataset.GenSettings` fields (default: the paper-faithful
    640 x 480 frames and 1.5-4 m starts).
    """
    import cosim.dataset as ds
    import policies.data as pdata
    from cosim.scenario import SCENES
    from cosim.sensor_nodes import CameraNode, LidarNode
    from cosim.world import World
    from cosim.world_process import WorldNode
    from policies.control.docking import DockingStateMachine
    from policies.nodes import ControllerNode, PolicyNode

    if samples < 1:
        raise ValueError(f"bench_dataset: samples must be >= 1, got {samples}")
    settings = {"require_success": False, "chunk_size": samples, **settings}
    s = ds.GenSettings.from_kwargs(settings)
    acc: dict[str, float] = defaultdict(float)
    patches = [
        (World, "step", "physics"),
        (WorldNode, "step", "world_node"),
        (CameraNode, "step", "rendering"),
        (LidarNode, "step", "lidar"),
        (DockingStateMachine, "update", "dwa"),
        (ControllerNode, "step", "controller_node"),
        (PolicyNode, "step", "policy"),
        (pdata.ShardWriter, "add", "writing"),
        (pdata.ShardWriter, "flush", "writing"),
    ]
    with tempfile.TemporaryDirectory(prefix="bench_dataset_") as tmp, _timed(patches, acc):
        out = Path(tmp) / "ds"
        orig_build = ds.build_sample

        def timed_build(*a: Any, **k: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return orig_build(*a, **k)
            finally:
                acc["writing"] += time.perf_counter() - t0

        ds.build_sample = timed_build
        try:
            t0 = time.perf_counter()
            summary = ds.generate(out, samples, workers=1, seed=seed, progress=False, **settings)
            full_wall = time.perf_counter() - t0
        finally:
            ds.build_sample = orig_build
        reader = pdata.DatasetReader(out)
        metas = [reader.fields(i, ["meta"])["meta"] for i in reader.index.ids()]
        reader.close()
    gen_wall = summary["run"]["wall_s"]
    split = {
        "physics": acc["physics"],
        "world_publish": acc["world_node"] - acc["physics"],
        "rendering": acc["rendering"],
        "lidar": acc["lidar"],
        "dwa": acc["dwa"],
        "controller_other": acc["controller_node"] - acc["dwa"],
        "policy": acc["policy"],
        "writing": acc["writing"],
    }
    split["other"] = max(0.0, gen_wall - sum(split.values()))
    # Baseline: the same episodes (the attempt each sample came from), bare.
    scenes = list(SCENES)
    plans = [ds.plan_attempt(seed, m["sample_id"], m["attempt"], scenes, s) for m in metas]
    t0 = time.perf_counter()
    bare = [_bare_rollout(p, s) for p in plans]
    bare_wall = time.perf_counter() - t0
    # Second baseline: the expert rollout with the LiDAR node its controller needs (IMU, obstacles),
    # no camera: what generation costs beyond the closed loop itself.
    from cosim.runner import run_in_process

    t0 = time.perf_counter()
    nocam = [run_in_process(p.scenario(s), with_camera=False)[0] for p in plans]
    nocam_wall = time.perf_counter() - t0
    bare_sim = sum(r["sim_time_s"] for r in bare)
    nocam_sim = sum(r["sim_time_s"] for r in nocam)
    sim = sum(m["episode_sim_time_s"] for m in metas)
    successes = sum(bool(m["success"]) for m in metas)
    ep_per_min = 60.0 * len(metas) / gen_wall
    rate = successes / len(metas) if metas else 0.0
    accepted_per_min = ep_per_min * rate
    proj_h = GOAL_SAMPLES / (accepted_per_min * GOAL_CORES) / 60.0 if accepted_per_min > 0 else None
    proj_h_all = GOAL_SAMPLES / (ep_per_min * GOAL_CORES) / 60.0
    return {
        "what": "dataset",
        "samples": len(metas),
        "settings": {
            k: v for k, v in s.to_dict().items() if k in ("width", "height", "distance_m", "timeout_s")
        },
        "generate_wall_s": round(gen_wall, 3),
        "generate_call_wall_s": round(full_wall, 3),  # + summary, plots, contact sheet
        "sim_time_s": round(sim, 3),
        "realtime_factor": round(sim / gen_wall, 3),
        "episodes_per_min_1_worker": round(ep_per_min, 3),
        "expert_success_rate": round(rate, 3),
        "accepted_samples_per_min_1_worker": round(accepted_per_min, 3),
        "time_split_s": {k: round(v, 3) for k, v in split.items()},
        "time_split_frac": {k: round(v / gen_wall, 3) for k, v in split.items()},
        "generate_wall_per_sim_s": round(gen_wall / sim, 4),
        "baseline_bare_rollout_wall_s": round(bare_wall, 3),
        "baseline_bare_sim_time_s": round(bare_sim, 3),
        "baseline_bare_failures": [r["failure"] for r in bare],
        "baseline_bare_wall_per_sim_s": round(bare_wall / bare_sim, 4),
        "ratio_generate_over_bare_per_sim_s": round((gen_wall / sim) / (bare_wall / bare_sim), 3),
        "baseline_no_camera_wall_s": round(nocam_wall, 3),
        "baseline_no_camera_sim_time_s": round(nocam_sim, 3),
        "ratio_generate_over_no_camera": round(gen_wall / nocam_wall, 3),
        "projection_10k_on_2_cores_h": round(proj_h, 2) if proj_h is not None else None,
        "projection_10k_on_2_cores_h_if_all_succeeded": round(proj_h_all, 2),
        "goal_h": GOAL_HOURS,
        "meets_goal": proj_h is not None and proj_h <= GOAL_HOURS,
    }


def main() -> int:
    import argparse
    import json

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--samples", type=int, default=4)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--timeout-s", type=float, default=60.0)
    args = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    print(
        json.dumps(
            bench_dataset(args.samples, width=args.width, height=args.height, timeout_s=args.timeout_s)
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
