"""Soak and chaos: many episodes in one run must not leak, killed nodes must not hang a run.

    cosim bench soak --episodes 100 [--scenario FILE] [--warmup K] [--out DIR] [--json]
    cosim bench chaos --episodes 20 [--seed S] [--scenario FILE] [--out DIR] [--json]

**Soak** runs one multi-process run of N episodes and reads ``/proc`` of every node process
(and of this one, the launcher holding the router) each time an episode ends: resident memory
(VmRSS) and open file descriptors. After ``--warmup`` episodes (caches, pools, the recorder's
first files) nothing should grow: the goal is RSS growth under 5 % and no descriptor growth
from the warm-up sample to the last, and no process of the run left once it is over (every
child runs in its own process group; any member of one still alive is an orphan). It also
projects the memory growth to 100 episodes from a least-squares slope over the samples after
the warm-up, so a short run says what a long one would do (a projection, reported as one).

**Chaos** runs N episodes with a ``node: {kill: random, ...}`` fault (``cosim/scenario.py``):
in every episode a process drawn from the lockstep participants is SIGKILLed at a time drawn in
a window, and restarted. Every episode must end with a typed result (success, or a failure code
such as ``node_died:policy`` or ``timeout``), none may hang (its wall time stays under the run's
per-episode limit), the report must be complete (report.json with N episodes, report.md, the
plots), and no process may be left.

Both write a normal run folder (report, plots, MCAP) and print a JSON summary; exit status 0 when
every goal holds, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from cosim.bench.figures import figure

log = logging.getLogger(__name__)

RSS_GROWTH_GOAL = 0.05
PROJECT_TO_EPISODES = 100
TYPED_FAILURE = re.compile(r"[a-z_]+(:[a-z_]+)?")  # e.g. timeout, collision, node_died:policy

# A short docking episode (1.2-1.4 m in front of the dock, small images): the cheapest one that
# still runs every process of the graph, recording included.
DEFAULT_SCENARIO = """
name: {name}
seed: {seed}
episodes: {episodes}
world: {{scene: bedroom, randomize: {{textures: true, lighting: true, clutter: 1}}}}
robot: {{start: {{distance_m: [1.2, 1.4], bearing_deg: [-10, 10], heading_deg: [-15, 15]}}}}
sensors: {{camera: {{width: 160, height: 120, rate_hz: 5}}}}
policy: expert
pass: {{success_rate_min: 0.0, timeout_s: 30}}
"""
CHAOS_FAULT = """faults:
  - {at_s: 1.0, node: {kill: random, window_s: 6.0, restart: true}}
"""


@dataclass
class ProcSample:
    rss_kb: int
    """VmRSS: everything resident, shared-memory pages this process touched included."""
    fds: int
    shmem_kb: int = 0
    """RssShmem: the part of ``rss_kb`` that is shared memory (the publishers' SHM pools, 32 MiB
    each, map into every process that sends or receives through them); a step of a pool's size
    here is a pool mapped, not a leak, which shows in the private rest."""


def sample_process(pid: int) -> ProcSample | None:
    """Resident memory and open descriptors of ``pid`` from /proc; None once it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            fields = dict(line.split(":", 1) for line in f if ":" in line)
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None

    def kb(name: str) -> int:
        return int(fields.get(name, "0 kB").split()[0])

    return ProcSample(kb("VmRSS"), fds, kb("RssShmem"))


def processes_in_groups(pgids: set[int]) -> list[dict[str, Any]]:
    """Live (not zombie) processes whose process group is one of ``pgids``."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
        # comm is in parentheses and may hold spaces: split after the last ')'.
        comm = stat[stat.find("(") + 1 : stat.rfind(")")]
        state, _ppid, pgrp = stat[stat.rfind(")") + 2 :].split()[:3]
        if int(pgrp) in pgids and state != "Z":
            found.append({"pid": int(entry), "pgid": int(pgrp), "comm": comm, "state": state})
    return found


def wait_for_no_orphans(pgids: set[int], timeout_s: float = 5.0) -> list[dict[str, Any]]:
    """The run's process groups, polled until they are empty or ``timeout_s`` is over."""
    deadline = time.monotonic() + timeout_s
    while True:
        left = processes_in_groups(pgids)
        if not left or time.monotonic() >= deadline:
            return left
        time.sleep(0.1)


@dataclass
class EpisodeSampler:
    """Called on every poll of the run loop; samples /proc each time an episode has ended."""

    results_path: Path
    rows: list[dict[str, Any]] = field(default_factory=list)
    pgids: set[int] = field(default_factory=set)
    _episodes: int = 0

    def __call__(self, launcher) -> None:
        pids = launcher.pids()
        self.pgids.update(pids.values())  # each child leads its own process group
        try:
            with open(self.results_path) as f:
                done = sum(1 for _ in f)
        except FileNotFoundError:
            return
        if done <= self._episodes:
            return
        self._episodes = done
        procs = {name: sample_process(pid) for name, pid in pids.items()}
        procs["launcher"] = sample_process(os.getpid())
        self.rows.append(
            {"episodes": done, "wall_s": time.monotonic(), "procs": {n: s for n, s in procs.items() if s}}
        )


def summarize_growth(rows: list[dict[str, Any]], warmup: int) -> dict[str, Any]:
    """Per process: RSS and descriptors at the warm-up sample and the last, growth, and the RSS
    growth projected to :data:`PROJECT_TO_EPISODES` episodes from the slope after warm-up."""
    base_row = next((r for r in rows if r["episodes"] >= warmup), None)
    if base_row is None or base_row is rows[-1]:
        return {"error": f"need samples after the warm-up of {warmup} episodes; got {len(rows)}"}
    out: dict[str, Any] = {}
    for name, base in base_row["procs"].items():
        series = [
            (r["episodes"], r["procs"][name].rss_kb)
            for r in rows
            if r["episodes"] >= base_row["episodes"] and name in r["procs"]
        ]
        # The world exits with its last episode's line: its last sample may be the one before.
        end_row = next(r for r in reversed(rows) if name in r["procs"])
        if end_row is base_row:
            out[name] = {"error": "no sample after the warm-up (the process died or was restarted)"}
            continue
        end = end_row["procs"][name]
        slope = _slope(series)
        projected = base.rss_kb + slope * (PROJECT_TO_EPISODES - base_row["episodes"])
        out[name] = {
            "rss_mb_warm": round(base.rss_kb / 1024, 1),
            "rss_mb_last": round(end.rss_kb / 1024, 1),
            "rss_growth": _growth(base.rss_kb, end.rss_kb),
            "rss_kb_per_episode": round(slope, 1),
            "rss_growth_projected_100": _growth(base.rss_kb, projected),
            "shmem_mb_warm": round(base.shmem_kb / 1024, 1),
            "shmem_mb_last": round(end.shmem_kb / 1024, 1),
            "private_growth": _growth(base.rss_kb - base.shmem_kb, end.rss_kb - end.shmem_kb),
            "fds_warm": base.fds,
            "fds_last": end.fds,
            "last_sample_after_episodes": end_row["episodes"],
        }
    return out


def _growth(before_kb: float, after_kb: float) -> float | None:
    """``after_kb`` over ``before_kb``, minus one, to 4 places; None without a baseline."""
    return round(after_kb / before_kb - 1, 4) if before_kb > 0 else None


def _slope(points: list[tuple[int, int]]) -> float:
    n = len(points)
    if n < 2:
        return 0.0
    mx = sum(p[0] for p in points) / n
    my = sum(p[1] for p in points) / n
    sxx = sum((p[0] - mx) ** 2 for p in points)
    return sum((p[0] - mx) * (p[1] - my) for p in points) / sxx if sxx else 0.0


def _scenario_file(out: Path, kind: str, episodes: int, seed: int, source: str | None) -> Path:
    path = out.parent / f"{out.name}.scenario.yaml"
    if source:
        text = Path(source).read_text()
    else:
        text = DEFAULT_SCENARIO.format(name=kind, seed=seed, episodes=episodes)
    if kind == "chaos" and "kill: random" not in text:
        if "\nfaults:" in text:
            raise ValueError(
                f"{source}: a chaos scenario with faults of its own needs a node: {{kill: random}}"
            )
        text += CHAOS_FAULT
    path.write_text(text)
    return path


def _run(
    kind: str,
    episodes: int,
    seed: int,
    scenario: str | None,
    out: Path | None,
    monitor_factory: Callable[[Path], EpisodeSampler],
):
    from cosim.run import command as run_cmd
    from cosim.scenario import load_scenario

    out = out or run_cmd.new_run_dir(Path("runs"), f"bench-{kind}")
    out.mkdir(parents=True, exist_ok=True)
    sc = load_scenario(_scenario_file(out, kind, episodes, seed, scenario)).with_overrides(
        episodes=episodes, seed=seed
    )
    sampler = monitor_factory(out / "episodes.jsonl")
    t0 = time.perf_counter()
    report = run_cmd.run_scenario(sc, policy=None, out_dir=out, monitor=sampler)
    wall = time.perf_counter() - t0
    orphans = wait_for_no_orphans(sampler.pgids)
    return sc, out, report.to_dict(), sampler, orphans, wall


def soak(
    episodes: int,
    warmup: int | None = None,
    scenario: str | None = None,
    seed: int = 0,
    out: Path | None = None,
) -> dict[str, Any]:
    warmup = warmup if warmup is not None else max(1, episodes // 5)
    if episodes < warmup + 2:
        raise ValueError(f"soak: --episodes must be at least warm-up + 2 ({warmup + 2}), got {episodes}")
    sc, out, report, sampler, orphans, wall = _run("soak", episodes, seed, scenario, out, EpisodeSampler)
    growth = summarize_growth(sampler.rows, warmup)
    procs = {k: v for k, v in growth.items() if isinstance(v, dict)}
    worst = max((v.get("rss_growth") or 0.0 for v in procs.values() if "error" not in v), default=None)
    worst_projected = max(
        (v.get("rss_growth_projected_100") or 0.0 for v in procs.values() if "error" not in v), default=None
    )
    fd_growth = {n: v["fds_last"] - v["fds_warm"] for n, v in procs.items() if "fds_last" in v}
    goals = {
        "rss_growth_under_5pct": worst is not None and worst < RSS_GROWTH_GOAL,
        "no_fd_growth": bool(fd_growth) and all(d <= 0 for d in fd_growth.values()),
        "no_orphans": not orphans,
        "every_episode_reported": report["episodes_missing"] == 0,
        "processes_survived": "error" not in growth and all("error" not in v for v in procs.values()),
    }
    return {
        "kind": "soak",
        "scenario": sc.name,
        "episodes": episodes,
        "warmup_episodes": warmup,
        "run_dir": str(out),
        "wall_s": round(wall, 1),
        "wall_s_per_episode": round(wall / episodes, 1),
        "rss_growth_worst": worst,
        "rss_growth_projected_100_worst": worst_projected,
        "fd_growth": fd_growth,
        "processes": growth,
        "orphans": orphans,
        "samples": [
            {"episodes": r["episodes"], **{n: asdict(s) for n, s in r["procs"].items()}} for r in sampler.rows
        ],
        "figures": [
            figure(
                "soak_rss_growth_worst",
                worst,
                "fraction",
                None,
                f"none (each process against itself after {warmup} warm-up episodes)",
                goal=f"< {RSS_GROWTH_GOAL}",
                met=goals["rss_growth_under_5pct"],
            ),
            figure(
                f"soak_rss_growth_projected_{PROJECT_TO_EPISODES}_worst",
                worst_projected,
                "fraction",
                None,
                "none (a projection from the slope after the warm-up)",
            ),
            figure("soak_wall_per_episode", wall / episodes, "s", None, "none"),
        ],
        "goals": goals,
        "passed": all(goals.values()),
    }


def chaos(
    episodes: int, seed: int = 0, scenario: str | None = None, out: Path | None = None
) -> dict[str, Any]:
    sc, out, report, sampler, orphans, wall = _run("chaos", episodes, seed, scenario, out, EpisodeSampler)
    limit = sc.pass_.timeout_s * 4 + 60  # run_processes' per-episode share of its wall limit
    eps = report["episodes"]
    kills = report.get("node_kills", [])
    untyped = [e["index"] for e in eps if not e["success"] and not TYPED_FAILURE.fullmatch(str(e["failure"]))]
    slow = [e["index"] for e in eps if e.get("wall_time_s") is not None and e["wall_time_s"] > limit]
    files = ["report.json", "report.md", *[f"plots/episode_{e['index']:03d}.png" for e in eps]]
    missing_files = [f for f in files if not (out / f).is_file()]
    drawn = _drawn_kills(sc, eps)
    done = sorted((k["episode"], k["node"]) for k in kills)
    goals = {
        "every_episode_typed": len(eps) == episodes and not untyped,
        "no_hang": not slow and report.get("episodes_missing", 0) == 0,
        "report_complete": not missing_files,
        "kills_as_drawn": done == sorted((d["episode"], d["node"]) for d in drawn if d["reached"]),
        "no_orphans": not orphans,
    }
    return {
        "kind": "chaos",
        "scenario": sc.name,
        "episodes": episodes,
        "seed": seed,
        "run_dir": str(out),
        "wall_s": round(wall, 1),
        "kills": kills,
        "drawn_kills": drawn,
        "results": [{"index": e["index"], "success": e["success"], "failure": e["failure"]} for e in eps],
        "untyped_episodes": untyped,
        "episodes_over_limit": slow,
        "missing_files": missing_files,
        "node_failures": report.get("node_failures", []),
        "orphans": orphans,
        "figures": [
            figure(
                "chaos_typed_episodes",
                len(eps) - len(untyped),
                "episodes",
                episodes,
                "episodes run",
                goal="all typed",
                met=goals["every_episode_typed"],
            ),
            figure("chaos_kills", len(kills), "kills", len(drawn), "kills drawn (reached or not)"),
        ],
        "goals": goals,
        "passed": all(goals.values()),
    }


def _drawn_kills(sc, episodes: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each episode's planned kills; ``reached``: the episode lasted until the drawn time (an
    episode that ended earlier, docked or aborted, is rightly left alone)."""
    out = []
    for e in episodes:
        for i, f in enumerate(sc.faults_of("node")):
            node, at_s = f.params.draw(sc.seed, e["index"], i, f.at_s)
            reached = e["sim_time_s"] >= at_s
            out.append({"episode": e["index"], "node": node, "t_s": round(at_s, 3), "reached": reached})
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int, default=None, help="soak/chaos: episodes in the run")
    parser.add_argument("--warmup", type=int, default=None, help="soak: episodes before the baseline sample")
    parser.add_argument("--seed", type=int, default=0, help="soak/chaos: scenario seed (chaos: which kills)")
    parser.add_argument(
        "--scenario", default=None, help="soak/chaos: scenario file (default: a short 1.3 m docking episode)"
    )
    parser.add_argument(
        "--out", default=None, help="soak/chaos: run folder (default: a new runs/bench-KIND-...)"
    )


def run(what: str, args: argparse.Namespace) -> dict[str, Any]:
    episodes = args.episodes if args.episodes is not None else (100 if what == "soak" else 20)
    if episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {episodes}")
    out = Path(args.out) if args.out else None
    if what == "soak":
        return soak(episodes, warmup=args.warmup, scenario=args.scenario, seed=args.seed, out=out)
    return chaos(episodes, seed=args.seed, scenario=args.scenario, out=out)


def bench_output(what: str, args: argparse.Namespace, result: dict[str, Any]) -> dict[str, Any]:
    """``result`` in the shape of ``cosim bench --json`` (one section, the command that reproduces
    it, the CPU count), so :mod:`cosim.bench.results` renders it beside the other sections;
    ``passed`` stays at the top for the exit code."""
    command = [f"cosim bench {what}", f"--episodes {result['episodes']}", f"--seed {args.seed}"]
    if what == "soak":
        command.append(f"--warmup {result['warmup_episodes']}")
    if args.scenario:
        command.append(f"--scenario {args.scenario}")
    return {
        "quick": False,
        "cpu_count": os.cpu_count(),
        "command": " ".join([*command, "--json"]),
        "passed": result["passed"],
        "sections": {what: result},
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cosim.bench.soak", description=__doc__.split("\n\n")[0])
    parser.add_argument("what", choices=["soak", "chaos"], help="which benchmark")
    add_arguments(parser)
    parser.add_argument("--json", action="store_true", help="one line of JSON")
    args = parser.parse_args(argv)
    logging.basicConfig(level="INFO", format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        result = bench_output(args.what, args, run(args.what, args))
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(result) if args.json else json.dumps(result, indent=2))
    return 0 if result["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
