"""``cosim bench run``: one nominal episode with every process (``cosim.run.command.run_scenario``),
with and without the recorder, same call: wall time, realtime factor, recorder overhead."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

from cosim.bench.figures import figure

GOALS = {"run_rtf": 0.5}


def section(quick: bool = False, scenario_path: str | Path = "scenarios/nominal.yaml") -> dict[str, Any]:
    """Wall time and RTF of one nominal episode of the expert as processes; recorder on vs off, same call.

    With ``quick`` the episode timeout is cut to 15 s of sim time (RTF is a rate, so it is
    still comparable; the docking may not finish).
    """
    import yaml

    from cosim.run.command import run_scenario
    from cosim.scenario import load_scenario

    src = Path(scenario_path)
    data = yaml.safe_load(src.read_text())
    data["episodes"] = 1
    if quick:
        data.setdefault("pass", {})["timeout_s"] = 15
    tmp = Path(tempfile.mkdtemp(prefix="cosim_bench_run_"))
    path = tmp / "nominal_bench.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    sc = load_scenario(path)
    out: dict[str, dict[str, Any]] = {}
    for record in (True, False):
        # The expert, whatever the main job runs: the figure is the harness's speed, and its
        # workload stays the one the earlier figures measured.
        rep = run_scenario(
            sc, policy="expert", out_dir=tmp / ("rec" if record else "norec"), record=record
        ).to_dict()
        ep = rep["episodes"][0] if rep["episodes"] else {}
        sim_s = float(ep.get("sim_time_s", 0.0))
        ep_wall = float((ep.get("extra") or {}).get("wall_time_s") or ep.get("wall_time_s") or 0.0)
        out["recorder" if record else "no_recorder"] = {
            "wall_time_s": rep["wall_time_s"],
            "realtime_factor": rep["realtime_factor"],
            "sim_time_s": sim_s,
            "episode_wall_s": ep_wall,
            "episode_rtf": sim_s / ep_wall if ep_wall else None,
            "success": ep.get("success"),
            "failure": ep.get("failure"),
        }
    r, n = out["recorder"], out["no_recorder"]
    goal = GOALS["run_rtf"]
    rtf = r["realtime_factor"] or 0.0
    # Wall per simulated second, so a run that ended at another tick is still comparable.
    rec_cost = (r["wall_time_s"] / max(r["sim_time_s"], 1e-9)) / (
        n["wall_time_s"] / max(n["sim_time_s"], 1e-9)
    )
    figures = [
        figure(
            "run_realtime_factor", rtf, "sim s / wall s", 1.0, "realtime", goal=f">= {goal}", met=rtf >= goal
        ),
        figure("run_wall_time", r["wall_time_s"], "s", r["sim_time_s"], "simulated time of the episode"),
        figure(
            "recorder_overhead",
            r["wall_time_s"] / max(r["sim_time_s"], 1e-9),
            "wall s per sim s",
            n["wall_time_s"] / max(n["sim_time_s"], 1e-9),
            "same episode without the recorder",
            ratio=rec_cost,
        ),
    ]
    if r["episode_rtf"]:
        figures.insert(
            1,
            figure(
                "episode_realtime_factor",
                r["episode_rtf"],
                "sim s / wall s",
                1.0,
                "realtime (episode only, without process start-up)",
                goal=f">= {goal}",
                met=r["episode_rtf"] >= goal,
            ),
        )
    return {
        "figures": figures,
        "detail": {
            **out,
            "cpu_count": os.cpu_count(),
            "scenario": str(src),
            "quick_timeout_s": 15 if quick else None,
        },
    }
