"""Independent closed-loop episodes in parallel, resumable: the engine of ``cosim compare`` and ``sweep``.

One task is one episode: a scenario (policy and policy arguments applied), a policy, an episode
index. :func:`run_episode` runs it in-process (every node of the graph on the in-memory bus,
lockstep, :func:`cosim.run.graph.run_in_process` with only that episode), so its result is a pure
function of the task: the same whatever the number of workers, which worker runs it, in which
order, or whether it ran before an interruption. Seeds follow ``cosim run``: episode ``i`` uses
``seed + i``, so every policy meets the same starts.

:func:`run_tasks` runs tasks on local worker processes (``spawn``: MuJoCo and EGL contexts are
created inside each; one core each, as the dataset's workers) or, with ``ray_address``, as Ray
tasks (the same function body). The parent alone writes results: one JSON file per task under
``OUT/episodes/`` (written to a temporary name, then renamed), stamped with the task's
fingerprint (sha256 of the scenario in full, policy and index). A rerun reads what is there and
runs only tasks without a file of the same fingerprint; a task whose scenario or arguments changed
runs again. The code's version is not in the fingerprint: after changing the stack, use a new
``--out``.

Link faults (command latency, packet loss) act between processes in ``cosim run``; here they are
applied by the same sender-side shaper on the in-memory bus (``with_link_faults``), in sim time.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cosim.scenario import Scenario

log = logging.getLogger(__name__)

#: The keys of a task record that depend on the machine, not on the task (left out of comparisons).
WALL_CLOCK_KEYS = ("wall_time_s",)


@dataclass(frozen=True)
class EpisodeTask:
    """One episode to run; ``key`` names its result file, ``labels`` say where it belongs."""

    key: str
    scenario: Scenario
    policy: str
    index: int
    labels: dict[str, Any] = field(default_factory=dict)

    def fingerprint(self) -> str:
        text = json.dumps(
            {"scenario": self.scenario.to_dict(), "policy": self.policy, "index": self.index},
            sort_keys=True,
            default=str,
        )
        return hashlib.sha256(text.encode()).hexdigest()


def run_episode(task: EpisodeTask) -> dict[str, Any]:
    """Run ``task`` in this process; the episode's record (final errors, verdict, failure)."""
    from cosim.run.graph import run_in_process
    from cosim.run.report import EpisodeResult, episode_failures

    t0 = time.perf_counter()
    results = run_in_process(task.scenario, task.policy, episodes=[task.index], with_link_faults=True)
    r = results[0]
    ep = EpisodeResult(
        index=r["index"],
        seed=r["seed"],
        success=bool(r["success"]),
        final_position_error_m=r["final_position_error_m"],
        final_heading_error_deg=r["final_heading_error_deg"],
        sim_time_s=r["sim_time_s"],
        path_length_m=r["path_length_m"],
        collisions=r["collisions"],
        failure=r["failure"],
    )
    reasons = episode_failures(task.scenario.pass_, ep)
    status = r.get("dock_status") or {}
    return {
        "key": task.key,
        "fingerprint": task.fingerprint(),
        "labels": task.labels,
        "policy": task.policy,
        **{k: v for k, v in ep.to_dict().items() if k != "success"},
        # Passed the scenario's criteria (cosim run's verdict), not only the world's docking test.
        "success": not reasons,
        "reasons": reasons,
        "plates_touching": r.get("plates_touching"),
        "collided_with": r.get("collided_with"),
        "dock_phase": status.get("phase"),
        "dock_message": status.get("message"),
        "start_pose": r.get("start_pose"),
        "wall_time_s": round(time.perf_counter() - t0, 3),
    }


class ResultStore:
    """``OUT/episodes/<key>.json``, one file per finished task (see the module docstring)."""

    def __init__(self, root: Path) -> None:
        self.dir = Path(root) / "episodes"
        self.dir.mkdir(parents=True, exist_ok=True)

    def path(self, task: EpisodeTask) -> Path:
        return self.dir / f"{task.key}.json"

    def load(self, task: EpisodeTask) -> dict[str, Any] | None:
        """The stored record of ``task``, or None (absent, unreadable, or of another task)."""
        p = self.path(task)
        try:
            record = json.loads(p.read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError):
            log.warning("%s: unreadable result, running the episode again", p)
            return None
        if not isinstance(record, dict) or record.get("fingerprint") != task.fingerprint():
            log.info("%s: result of another scenario or arguments, running the episode again", p)
            return None
        return record

    def save(self, task: EpisodeTask, record: dict[str, Any]) -> None:
        p = self.path(task)
        tmp = p.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(record, allow_nan=False, default=_plain))
        tmp.replace(p)  # atomic: an interrupted write never leaves a half file under the real name


def _plain(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"cannot write {type(o).__name__} to JSON")


def _worker_init(log_level: int) -> None:
    from bridge.malloc import tune_malloc

    os.environ.setdefault("MUJOCO_GL", "egl")
    tune_malloc()  # a worker runs many scenes: see bridge.malloc
    logging.basicConfig(level=log_level, format="%(levelname)s %(name)s: %(message)s")


def run_tasks(
    tasks: Sequence[EpisodeTask],
    *,
    out: Path,
    workers: int = 1,
    ray_address: str | None = None,
    on_done: Callable[[dict[str, Any]], None] | None = None,
    runner: Callable[[EpisodeTask], dict[str, Any]] = run_episode,
) -> list[dict[str, Any]]:
    """Records of ``tasks`` in their order, running those not stored in ``out`` yet.

    ``workers`` 1 runs in this process; more: that many local worker processes; ``ray_address``
    (``local``: a private single-machine instance) runs them as Ray tasks with ``workers`` CPUs
    for a local instance. ``on_done`` hears every record, stored ones first (progress bars).
    ``runner`` replaces :func:`run_episode` (tests); it must be importable by the workers.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"--workers: expected an integer >= 1, got {workers!r}")
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise ValueError("run_tasks: task keys must be unique")
    store = ResultStore(out)
    records: dict[str, dict[str, Any]] = {}
    todo = []
    for t in tasks:
        rec = store.load(t)
        if rec is None:
            todo.append(t)
        else:
            records[t.key] = rec
            if on_done is not None:
                on_done(rec)
    if records:
        log.info(
            "%d of %d episodes already in %s; running %d", len(records), len(tasks), store.dir, len(todo)
        )

    def finished(task: EpisodeTask, rec: dict[str, Any]) -> None:
        store.save(task, rec)
        records[task.key] = rec
        if on_done is not None:
            on_done(rec)

    if todo and ray_address:
        _run_ray(todo, workers, ray_address, runner, finished)
    elif todo and workers == 1:
        for t in todo:
            finished(t, runner(t))
    elif todo:
        _run_local(todo, workers, runner, finished)
    return [records[k] for k in keys]


def _run_local(
    todo: list[EpisodeTask],
    workers: int,
    runner: Callable[[EpisodeTask], dict[str, Any]],
    finished: Callable[[EpisodeTask, dict[str, Any]], None],
) -> None:
    import multiprocessing as mp

    level = logging.getLogger().level or logging.WARNING
    with ProcessPoolExecutor(
        max_workers=min(workers, len(todo)),
        mp_context=mp.get_context("spawn"),
        initializer=_worker_init,
        initargs=(max(level, logging.WARNING),),
    ) as pool:
        pending: dict[Future, EpisodeTask] = {pool.submit(runner, t): t for t in todo}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    finished(pending.pop(fut), fut.result())  # a worker's exception is raised here
        except BaseException:
            for fut in pending:  # what did not start stays undone; a rerun resumes from the files
                fut.cancel()
            raise


def _run_ray(
    todo: list[EpisodeTask],
    workers: int,
    address: str,
    runner: Callable[[EpisodeTask], dict[str, Any]],
    finished: Callable[[EpisodeTask, dict[str, Any]], None],
) -> None:
    from cosim.ray_session import ray_session

    with ray_session(address, workers, "episodes") as ray:
        remote = ray.remote(num_cpus=1)(_ray_task)
        pending = {remote.remote(runner, t): t for t in todo}
        log.info("ray: %d episode task(s) on %s", len(pending), address)
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    finished(pending.pop(ref), ray.get(ref))
        finally:
            for ref in pending:
                ray.cancel(ref)


def _ray_task(runner: Callable[[EpisodeTask], dict[str, Any]], task: EpisodeTask) -> dict[str, Any]:
    _worker_init(logging.WARNING)
    return runner(task)


# ---- statistics over records ----------------------------------------------------------------


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a success rate (95 % by default): honest at small ``n`` and at
    rates of 0 or 1, where the normal approximation collapses to a point."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def summarize(records: Iterable[dict[str, Any]]) -> dict[str, Any]:
    """Success rate (with its Wilson 95 % interval), final errors and failure codes of episodes."""
    recs = list(records)
    n = len(recs)
    k = sum(1 for r in recs if r["success"])
    lo, hi = wilson_interval(k, n)

    def stats(name: str) -> dict[str, float | None]:
        vals = sorted(float(r[name]) for r in recs if r.get(name) is not None)
        if not vals:
            return {"median": None, "mean": None, "max": None}
        mid = len(vals) // 2
        median = vals[mid] if len(vals) % 2 else 0.5 * (vals[mid - 1] + vals[mid])
        return {"median": median, "mean": sum(vals) / len(vals), "max": vals[-1]}

    failures: dict[str, int] = {}
    for r in recs:
        if not r["success"]:
            code = r.get("failure") or (r.get("reasons") or ["not docked"])[0]
            failures[code] = failures.get(code, 0) + 1
    return {
        "episodes": n,
        "successes": k,
        "success_rate": k / n if n else None,
        "success_rate_wilson95": [lo, hi],
        "final_position_error_m": stats("final_position_error_m"),
        "final_heading_error_deg": stats("final_heading_error_deg"),
        "failures": dict(sorted(failures.items(), key=lambda kv: (-kv[1], kv[0]))),
    }
