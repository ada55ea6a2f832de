"""``cosim compare``: every policy on every scenario with the same seeds, as one matrix.

For each (scenario, policy) cell the scenario runs ``episodes`` episodes (default: the file's
count) with that policy, episode ``i`` on seed ``seed + i`` for every policy, so the policies meet
the same starts, scenes and fault draws. Episodes are independent tasks of
:mod:`cosim.run.episodes` (in-process, local workers or Ray, resumable from ``OUT/episodes``).

The ``expert`` is the privileged reference: it reads the true dock pose
(``oracle/dock_pose``), so its row says what the controller can do when perception is perfect;
the perception policies (``marker``, ``dvdp``) are the ones compared. A cell whose policy cannot
start (a ``dvdp`` without a checkpoint, arguments the policy refuses) is reported as not run,
with the reason, and the others run.

Policy arguments (``--policy-args``, repeatable): ``NAME=MAPPING`` where MAPPING is inline YAML
or JSON (``dvdp={ckpt: runs/x}``), or a YAML file mapping policy names to their arguments. They
replace the scenario file's ``policy_args`` for that policy; a policy given none keeps the file's
``policy_args`` when the file names that policy, else runs with none.

Output in ``OUT``: ``compare.json`` (every cell, its episodes' records), ``compare.md`` (the
matrix: success, median final errors, failure codes), ``compare.png`` (success-rate heat map).
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from cosim.run.episodes import EpisodeTask, run_tasks, summarize
from cosim.scenario import KNOWN_POLICIES, Scenario, ScenarioError, load_scenario, policy_args_problem

log = logging.getLogger(__name__)


def is_privileged(policy: str) -> bool:
    """Whether ``policy`` reads the true dock pose (registered with ``reads_oracle``): it is shown
    as the reference, not compared."""
    from policies.registry import reads_oracle

    return reads_oracle(policy)


class CompareInputError(ValueError):
    """Bad command-line input: the message names the option or file and what was expected."""


def parse_policies(text: str) -> list[str]:
    names = [p.strip() for p in text.split(",") if p.strip()]
    if not names:
        raise CompareInputError("--policies: expected a comma-separated list of policy names, got none")
    unknown = [p for p in names if p not in KNOWN_POLICIES]
    if unknown:
        raise CompareInputError(
            f"--policies: unknown policy {unknown[0]!r}; expected some of {', '.join(KNOWN_POLICIES)}"
        )
    if len(set(names)) != len(names):
        raise CompareInputError(f"--policies: a policy is named twice in {text!r}")
    return names


def parse_policy_args(items: list[str] | None, policies: list[str]) -> dict[str, dict[str, Any]]:
    """``--policy-args`` items -> ``{policy: args}`` (see the module docstring)."""
    out: dict[str, dict[str, Any]] = {}
    for item in items or []:
        name, sep, text = item.partition("=")
        if sep and name.strip() in KNOWN_POLICIES:
            where = f"--policy-args {name.strip()}"
            try:
                value = yaml.safe_load(text) if text.strip() else {}
            except yaml.YAMLError as err:
                raise CompareInputError(
                    f"{where}: expected a YAML/JSON mapping, got {text!r} ({err})"
                ) from None
            entries = {name.strip(): value}
        else:
            path = Path(item)
            where = str(path)
            if not path.is_file():
                raise CompareInputError(
                    f"--policy-args: {item!r} is neither NAME=MAPPING (NAME one of "
                    f"{', '.join(KNOWN_POLICIES)}) nor a YAML file"
                )
            try:
                entries = yaml.safe_load(path.read_text())
            except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
                raise CompareInputError(f"{where}: cannot read the policy arguments: {err}") from None
            if not isinstance(entries, dict):
                raise CompareInputError(f"{where}: expected a mapping of policy name -> arguments")
        for pol, args in entries.items():
            if pol not in KNOWN_POLICIES:
                raise CompareInputError(
                    f"{where}: {pol!r}: unknown policy; expected one of {', '.join(KNOWN_POLICIES)}"
                )
            if args is None:
                args = {}
            if not isinstance(args, dict) or not all(isinstance(k, str) for k in args):
                raise CompareInputError(f"{where}: {pol}: expected a mapping of arguments, got {args!r}")
            if pol not in policies:
                log.warning("%s: arguments for %s, which is not among --policies", where, pol)
            out[pol] = {**out.get(pol, {}), **args}
    return out


def expand_scenarios(paths: list[str]) -> list[Path]:
    """Scenario files and folders (their ``*.yaml``, sorted) in the order given."""
    files: list[Path] = []
    for item in paths:
        p = Path(item)
        if p.is_dir():
            found = sorted(p.glob("*.yaml"))
            if not found:
                raise CompareInputError(f"{p}: no *.yaml scenario files in this folder")
            files += found
        elif p.is_file():
            files.append(p)
        else:
            raise CompareInputError(f"{p}: no such scenario file or folder")
    return files


def policy_start_problem(scenario: Scenario, policy: str) -> str | None:
    """Why ``policy`` cannot start on ``scenario`` (its arguments, a learned policy's checkpoint), or
    why the scenario cannot run in-process as compare and sweep run their episodes (a node fault)."""
    from cosim.run.graph import in_process_problem

    in_process = in_process_problem(scenario)
    if in_process is not None:
        return in_process
    problem = policy_args_problem(policy, scenario.policy_args)
    if problem is not None:
        key, message = problem
        return f"policy_args{'.' + key if key else ''}: {message}"
    from policies.registry import get_policy_spec

    if policy not in KNOWN_POLICIES:
        return None
    try:
        get_policy_spec(policy).check(scenario.policy_args)  # e.g. a learned policy's checkpoint
    except (TypeError, ValueError) as err:  # CheckpointError; TypeError: an unknown argument
        return str(err)
    return None


def cell_scenario(base: Scenario, policy: str, args: dict[str, dict[str, Any]], episodes: int | None):
    """``base`` set up for ``policy``: its arguments, the episode count."""
    if policy in args:
        policy_args = dict(args[policy])
    elif policy == base.policy:
        policy_args = dict(base.policy_args)
    else:
        policy_args = {}
    sc = dataclasses.replace(base, policy=policy, policy_args=policy_args)
    return sc.with_overrides(episodes=episodes) if episodes is not None else sc


def compare(
    scenario_paths: list[str],
    policies: list[str],
    *,
    out: Path,
    episodes: int | None = None,
    seed: int | None = None,
    policy_args: dict[str, dict[str, Any]] | None = None,
    workers: int = 1,
    ray_address: str | None = None,
    on_done: Callable[[dict[str, Any]], None] | None = None,
    on_total: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Run the matrix and write ``compare.json``, ``compare.md`` and ``compare.png`` to ``out``."""
    files = expand_scenarios(scenario_paths)
    bases: list[Scenario] = []
    for f in files:
        sc = load_scenario(f)  # ScenarioError: the caller exits 2
        if seed is not None:
            sc = sc.with_overrides(seed=seed)
        bases.append(sc)
    names = [sc.name for sc in bases]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise CompareInputError(f"two scenario files have the name {dupes[0]!r}; names label the matrix")
    cells: list[dict[str, Any]] = []
    tasks: list[EpisodeTask] = []
    for base in bases:
        for pol in policies:
            sc = cell_scenario(base, pol, policy_args or {}, episodes)
            cell = {
                "scenario": base.name,
                "file": base.source,
                "policy": pol,
                "privileged": is_privileged(pol),
                "policy_args": sc.policy_args,
                "seeds": sc.episode_seeds(),
            }
            problem = policy_start_problem(sc, pol)
            if problem is not None:
                log.warning("%s x %s: not run: %s", base.name, pol, problem)
                cell.update(status="not_run", error=problem)
            else:
                cell["status"] = "ran"
                tasks += [
                    EpisodeTask(f"{base.name}__{pol}__{i:04d}", sc, pol, i, {"scenario": base.name})
                    for i in range(sc.episodes)
                ]
            cells.append(cell)
    if on_total is not None:
        on_total(len(tasks))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    records = run_tasks(tasks, out=out, workers=workers, ray_address=ray_address, on_done=on_done)
    by_cell: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for rec in records:
        by_cell.setdefault((rec["labels"]["scenario"], rec["policy"]), []).append(rec)
    for cell in cells:
        if cell["status"] == "ran":
            recs = sorted(by_cell[(cell["scenario"], cell["policy"])], key=lambda r: r["index"])
            cell.update(summarize(recs))
            cell["episode_records"] = recs
    result = {
        "policies": policies,
        "reference": next((p for p in policies if is_privileged(p)), None),
        "scenarios": names,
        "episodes_per_cell": episodes,
        "cells": cells,
    }
    (out / "compare.json").write_text(json.dumps(result, indent=1, allow_nan=False))
    (out / "compare.md").write_text(render_markdown(result))
    plot_matrix(out / "compare.png", result)
    return result


def _cell(result: dict[str, Any], scenario: str, policy: str) -> dict[str, Any]:
    return next(c for c in result["cells"] if c["scenario"] == scenario and c["policy"] == policy)


def _policy_label(policy: str) -> str:
    return f"{policy} (privileged reference)" if is_privileged(policy) else policy


def _cm(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f} cm"


def _deg(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f} deg"


def render_markdown(
    result: dict[str, Any], title: str = "Policy comparison", command: str | None = None
) -> str:
    pols, scs = result["policies"], result["scenarios"]
    lines = [f"# {title}", ""]
    if command:
        counts = sorted({c["episodes"] for c in result["cells"] if c["status"] == "ran"})
        each = ", ".join(map(str, counts)) or "no"
        lines += [
            f"Generated by `{command}`: {each} episode(s) per cell. A small count: read the Wilson "
            "intervals before the rates.",
            "",
        ]
    lines.append(
        "Every policy on every scenario with the same seeds (episode i: the scenario's seed + i). "
        "Each cell: episodes docked within the scenario's criteria / episodes, success rate with its "
        "Wilson 95 % interval, median final position / heading error over all episodes, and the "
        "failure codes of the others."
    )
    if result.get("reference"):
        lines += [
            "",
            f"`{result['reference']}` is the privileged reference: it reads the true dock pose "
            "(`oracle/dock_pose`); the perception policies are the ones compared.",
        ]
    lines += ["", "| scenario | " + " | ".join(_policy_label(p) for p in pols) + " |"]
    lines.append("|---|" + "---|" * len(pols))
    for s in scs:
        row = []
        for p in pols:
            c = _cell(result, s, p)
            if c["status"] != "ran":
                row.append("not run (cannot start)")
                continue
            lo, hi = c["success_rate_wilson95"]
            fails = ", ".join(f"{k} x{v}" for k, v in c["failures"].items())
            pos, yaw = c["final_position_error_m"]["median"], c["final_heading_error_deg"]["median"]
            text = (
                f"**{c['successes']}/{c['episodes']}** ({c['success_rate']:.0%}, {lo:.0%}-{hi:.0%}); "
                f"{_cm(pos)} / {_deg(yaw)}"
            )
            row.append(text + (f"; {fails}" if fails else ""))
        lines.append(f"| {s} | " + " | ".join(r.replace("|", "\\|") for r in row) + " |")
    not_run = [c for c in result["cells"] if c["status"] != "ran"]
    if not_run:
        lines += ["", "## Not run", ""]
        root = str(Path(__file__).resolve().parents[1]) + "/"
        for c in not_run:
            # Paths inside the checkout relative to it: the table goes into the docs.
            lines.append(f"- {c['scenario']} x {c['policy']}: {c['error'].replace(root, '')}")
    return "\n".join(lines) + "\n"


def plot_matrix(path: Path, result: dict[str, Any]) -> Path:
    """Heat map of success rates, policies x scenarios; cells not run are grey and say so."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    pols, scs = result["policies"], result["scenarios"]
    rate = np.full((len(pols), len(scs)), np.nan)
    for i, p in enumerate(pols):
        for j, s in enumerate(scs):
            c = _cell(result, s, p)
            if c["status"] == "ran":
                rate[i, j] = c["success_rate"]
    fig, ax = plt.subplots(figsize=(1.6 + 1.3 * len(scs), 1.2 + 0.7 * len(pols)))
    cmap = plt.get_cmap("RdYlGn").with_extremes(bad="#bbbbbb")
    im = ax.imshow(np.ma.masked_invalid(rate), cmap=cmap, vmin=0.0, vmax=1.0, aspect="auto")
    for i, p in enumerate(pols):
        for j, s in enumerate(scs):
            c = _cell(result, s, p)
            text = "not run" if c["status"] != "ran" else f"{c['successes']}/{c['episodes']}"
            ax.text(j, i, text, ha="center", va="center", fontsize=9)
    ax.set_xticks(range(len(scs)), scs, rotation=30, ha="right")
    ax.set_yticks(range(len(pols)), [_policy_label(p).replace(" (", "\n(") for p in pols])
    fig.colorbar(im, ax=ax, label="success rate")
    ax.set_title("docked within the criteria, same seeds per scenario")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


__all__ = ["CompareInputError", "ScenarioError", "compare", "parse_policies", "parse_policy_args"]
