"""``cosim sweep``: success and final errors of each policy as one or two scenario parameters grow.

A sweep file (YAML, validated like a scenario: unknown keys, types and ranges are errors that name
``file:line: field``) names a base scenario and the parameters to vary::

    name: odometry_drift
    description: wheel-odometry scale and yaw-rate bias errors up to where every policy fails
    base: base/short_start.yaml          # relative to the sweep file
    policies: [expert, marker]           # default; --policies overrides
    episodes: 4                          # per value and policy (default: the base's count)
    threshold: 0.9                       # success rate the envelope must keep
    combine: zip                         # zip: the parameters move together; grid: every pair
    parameters:
      - field: faults.odometry.wheel_scale_error
        values: [0.0, 0.02, 0.05, 0.1]
      - field: faults.odometry.yaw_rate_bias_dps
        values: [0.0, 1.0, 2.5, 5.0]

``field`` is a path into the scenario in its file layout: ``faults.<type>.<field>`` (the base's
first fault of that type, added with defaults when the base has none; ``link`` and ``node``
faults need their own key in the base), ``faults[<i>].<type>.<field>``, ``<section>.<field>``
(``sensors.camera.rate_hz``, ``pass.timeout_s``), ``[k]`` for one element of a vector
(``faults.imu.gyro_bias_dps[2]``); a ``[min, max]`` range takes the value at both ends. Every value
is applied to the base and the scenario it makes is validated before anything runs: a value out of
the field's range is an error at that value's line. Values are listed in order of severity (each
parameter strictly increasing or strictly decreasing: light intensity falls as it gets harder).

Episode ``i`` of every value and policy runs seed ``seed + i`` (the same starts everywhere); the
episodes are independent tasks of :mod:`cosim.run.episodes`, so an interrupted sweep rerun with the same
``--out`` runs only what is missing (one file per (value, policy, episode)).

The envelope of a policy is the last value (in order of severity) up to which the success rate
stays at or above the threshold: every value before it passes too. Its 95 % interval comes from
the episode count through the Wilson score interval of each value's rate: the lower end is the
envelope computed with each interval's lower bound (what the episodes show for sure), the upper
end with each upper bound (what they cannot rule out). With ``grid`` the envelope runs along the
first parameter, one per value of the second.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import logging
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from cosim.run.compare import cell_scenario, policy_start_problem
from cosim.run.episodes import EpisodeTask, run_episode, run_tasks, summarize
from cosim.scenario import (
    FAULT_TYPES,
    KNOWN_POLICIES,
    MAX_FILE_BYTES,
    Scenario,
    ScenarioError,
    _build,
    _check_document,
    _compose,
    _describe,
    _Fail,
    _mapping_items,
    _scalar,
    load_scenario,
    param,
    parse_scenario,
)

log = logging.getLogger(__name__)

MAX_VALUES_PER_PARAMETER = 50
COMBINE = ("zip", "grid")
DEFAULT_POLICIES = ("expert", "marker")


@dataclass(frozen=True)
class SweepHeader:
    """The sweep file's scalar fields (``policies`` and ``parameters`` are read beside them)."""

    name: str = param(kind="str", doc="sweep name: letters, digits, _ . -; names its output folder")
    base: str = param(kind="str", doc="base scenario file, relative to the sweep file")
    description: str = param("", kind="str", allow_empty=True, doc="free text")
    episodes: int | None = param(
        kind="int", optional=True, lo=1, hi=10000, doc="episodes per value and policy (null: the base's)"
    )
    threshold: float = param(0.9, kind="float", lo=0.0, hi=1.0, doc="success rate the envelope keeps")
    combine: str = param("zip", kind="choice", choices=COMBINE, doc="zip: move together; grid: every pair")


@dataclass(frozen=True)
class SweepParameterHeader:
    field: str = param(kind="str", doc="scenario field path, e.g. faults.odometry.wheel_scale_error")


@dataclass(frozen=True)
class Level:
    """One point of the sweep: the parameter values and the scenario they make."""

    index: int
    values: tuple[float, ...]
    scenario: Scenario


@dataclass(frozen=True)
class Sweep:
    name: str
    description: str
    source: str
    base: Scenario
    policies: tuple[str, ...]
    episodes: int | None
    threshold: float
    combine: str
    fields: tuple[str, ...]
    values: tuple[tuple[float, ...], ...]
    levels: tuple[Level, ...]


# ---- reading -----------------------------------------------------------------------------------

_PART_RE = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)?((?:\[\d+\])*)\Z")


def _parts(path: str) -> list[tuple[str | None, list[int]]]:
    out = []
    for chunk in path.split("."):
        m = _PART_RE.match(chunk)
        if not chunk or m is None or (m.group(1) is None and not m.group(2)):
            raise ValueError(f"expected a path of names and [index] joined by '.', got {path!r}")
        out.append((m.group(1), [int(i) for i in re.findall(r"\d+", m.group(2) or "")]))
    return out


def apply_field(scenario: dict[str, Any], path: str, value: float) -> None:
    """Set ``path`` (see the module docstring) in a scenario dict (``Scenario.to_dict`` layout).

    Raises ValueError naming what does not exist or is not a number.
    """
    parts = _parts(path)
    head, head_idx = parts[0]
    if head == "faults":
        faults = scenario.setdefault("faults", [])
        if head_idx:
            if len(head_idx) != 1 or head_idx[0] >= len(faults):
                raise ValueError(f"the base scenario has {len(faults)} faults; no {path.split('.')[0]}")
            if len(parts) < 3:
                raise ValueError("expected faults[i].<type>.<field>")
            fault = faults[head_idx[0]]
            kind = parts[1][0]
            if kind not in fault:
                raise ValueError(f"faults[{head_idx[0]}] is not a {kind} fault")
            rest = parts[2:]
        else:
            if len(parts) < 3:
                raise ValueError("expected faults.<type>.<field>")
            kind = parts[1][0]
            if kind not in FAULT_TYPES:
                raise ValueError(f"unknown fault type {kind!r}; expected one of {', '.join(FAULT_TYPES)}")
            fault = next((f for f in faults if kind in f), None)
            if fault is None:
                required = [
                    f.name
                    for f in dataclasses.fields(FAULT_TYPES[kind])
                    if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
                ]
                if required:
                    raise ValueError(
                        f"the base scenario has no {kind} fault, and one needs {', '.join(required)}: "
                        f"add it to the base"
                    )
                fault = {"at_s": 0.0, kind: {}}
                faults.append(fault)
            rest = parts[2:]
        cls = FAULT_TYPES[kind]
        names = {f.name: f for f in dataclasses.fields(cls)}
        if len(rest) != 1 or rest[0][0] not in names:
            raise ValueError(f"expected one field of the {kind} fault: {', '.join(names)}")
        name, idx = rest[0]
        target = fault[kind]
        if name not in target:  # a fault added above: its defaults come from the parser
            default = names[name].default
            if default is dataclasses.MISSING:
                default = names[name].default_factory()
            target[name] = list(default) if isinstance(default, tuple) else default
        _set_number(target, name, idx, value, path)
        return
    node: Any = scenario
    for name, idx in parts[:-1]:
        if not isinstance(node, dict) or name not in node or idx:
            raise ValueError(f"no section {name!r} in the scenario")
        node = node[name]
    name, idx = parts[-1]
    if not isinstance(node, dict) or name not in node:
        raise ValueError(f"no field {name!r} there")
    _set_number(node, name, idx, value, path)


def _set_number(node: dict[str, Any], name: str, idx: list[int], value: float, path: str) -> None:
    current = node[name]
    if idx:
        if not isinstance(current, list) or len(idx) != 1 or idx[0] >= len(current):
            raise ValueError(f"{name} has no element {idx}")
        current[idx[0]] = value
        return
    if path.startswith("robot.start.") and isinstance(current, list):
        node[name] = [value, value]  # a [min, max] range: a fixed value
        return
    if isinstance(current, bool) or not (isinstance(current, int | float) or current is None):
        raise ValueError(f"{path} is not a number (it holds {current!r})")
    node[name] = value


def _monotone(values: list[float]) -> bool:
    pairs = list(itertools.pairwise(values))
    return all(a < b for a, b in pairs) or all(a > b for a, b in pairs)


def parse_sweep(text: str, source: str = "<string>") -> Sweep:
    """Parse and validate a sweep file's text; ScenarioError names the file, line and field."""
    if len(text) > MAX_FILE_BYTES:
        raise ScenarioError(source, None, "", f"more than {MAX_FILE_BYTES} characters")
    root = _compose(text, source)
    if root is None:
        raise ScenarioError(source, None, "", "expected a mapping with name, base and parameters")
    _check_document(root, source)
    fail = _Fail(source, root, "")
    header_fields = {f.name for f in dataclasses.fields(SweepHeader)}
    header_items, policies_node, params_node = [], None, None
    for key, key_node, value_node in _mapping_items(root, fail):
        if key == "policies":
            policies_node = value_node
        elif key == "parameters":
            params_node = value_node
        elif key in header_fields:
            header_items.append((key_node, value_node))
        else:
            allowed = ", ".join(sorted([*header_fields, "policies", "parameters"]))
            fail(key, f"unknown key (allowed here: {allowed})", key_node)
    header = _build(
        SweepHeader,
        yaml.MappingNode("tag:yaml.org,2002:map", header_items, root.start_mark, root.end_mark),
        fail,
    )
    if not re.match(r"[A-Za-z0-9][A-Za-z0-9_.\-]*\Z", header.name) or len(header.name) > 100:
        fail("name", f"expected letters, digits, _ . - (at most 100), got {header.name!r}")
    policies = list(DEFAULT_POLICIES)
    if policies_node is not None:
        sub = _Fail(source, policies_node, "policies")
        if not isinstance(policies_node, yaml.SequenceNode) or not policies_node.value:
            sub("", f"expected a list of policy names, got {_describe(policies_node)}")
        policies = []
        for i, item in enumerate(policies_node.value):
            name = _scalar(item) if isinstance(item, yaml.ScalarNode) else None
            if name not in KNOWN_POLICIES or name in policies:
                sub(
                    f"[{i}]",
                    f"expected one of {' | '.join(KNOWN_POLICIES)}, once, got {_describe(item)}",
                    item,
                )
            policies.append(name)
    base_path = Path(source).parent / header.base if source != "<string>" else Path(header.base)
    base_node = next(v for k, v in header_items if _scalar(k) == "base")
    try:
        base = load_scenario(base_path)
    except ScenarioError as err:
        _Fail(source, base_node, "base")("", f"the base scenario is not valid: {err}")
    if params_node is None:
        fail("", "missing required key 'parameters' (one or two scenario fields and their values)")
    psub = _Fail(source, params_node, "parameters")
    if not isinstance(params_node, yaml.SequenceNode) or not 1 <= len(params_node.value) <= 2:
        psub("", f"expected a list of one or two parameters, got {_describe(params_node)}")
    fields: list[str] = []
    values: list[tuple[float, ...]] = []
    value_nodes: list[list[yaml.Node]] = []
    for i, item in enumerate(params_node.value):
        isub = _Fail(source, item, f"parameters[{i}]")
        items = list(_mapping_items(item, isub))
        values_node = next((v for k, _, v in items if k == "values"), None)
        rest = [(kn, vn) for k, kn, vn in items if k != "values"]
        spec = _build(
            SweepParameterHeader,
            yaml.MappingNode("tag:yaml.org,2002:map", rest, item.start_mark, item.end_mark),
            isub,
        )
        if spec.field in fields:
            isub("field", f"{spec.field} is swept twice")
        try:
            apply_field(base.to_dict(), spec.field, 0.0)
        except ValueError as err:
            isub("field", str(err), next(kn for k, kn, _ in items if k == "field"))
        if values_node is None:
            isub("", "missing required key 'values' (the values, in order of severity)")
        vsub = _Fail(source, values_node, f"parameters[{i}].values")
        if (
            not isinstance(values_node, yaml.SequenceNode)
            or not 1 <= len(values_node.value) <= MAX_VALUES_PER_PARAMETER
        ):
            vsub(
                "",
                f"expected a list of 1 to {MAX_VALUES_PER_PARAMETER} numbers, got {_describe(values_node)}",
            )
        nums = []
        for j, vn in enumerate(values_node.value):
            v = _scalar(vn) if isinstance(vn, yaml.ScalarNode) else None
            if isinstance(v, bool) or not isinstance(v, int | float) or v != v or abs(v) == float("inf"):
                vsub(f"[{j}]", f"expected a finite number, got {_describe(vn)}", vn)
            nums.append(v)
        if (i == 0 or header.combine == "zip") and len(nums) > 1 and not _monotone(nums):
            vsub("", "expected values in order of severity: strictly increasing or strictly decreasing")
        fields.append(spec.field)
        values.append(tuple(nums))
        value_nodes.append(list(values_node.value))
    if header.combine == "zip" and len(values) == 2 and len(values[0]) != len(values[1]):
        psub(
            "",
            f"combine zip: expected as many values for both parameters, "
            f"got {len(values[0])} and {len(values[1])}",
        )
    if header.combine == "zip":
        combos = [tuple(range(len(values[0])))] * len(values)
        index_sets = list(zip(*combos, strict=True))
    else:
        index_sets = list(itertools.product(*[range(len(v)) for v in values]))
    levels = []
    for k, idx in enumerate(index_sets):
        d = base.to_dict()
        point = tuple(values[p][j] for p, j in enumerate(idx))
        for p, j in enumerate(idx):
            apply_field(d, fields[p], values[p][j])
        try:
            sc = parse_scenario(yaml.safe_dump(d, sort_keys=False), str(base_path))
        except ScenarioError as err:
            p = len(idx) - 1 if header.combine == "grid" else 0
            # Name the value that broke the scenario: the first whose field the error names.
            p = next(
                (q for q in range(len(fields)) if fields[q].split("[")[0].split(".")[-1] in err.field), p
            )
            node = value_nodes[p][idx[p]]
            _Fail(source, node, f"parameters[{p}].values[{idx[p]}]")(
                "", f"{fields[p]} = {values[p][idx[p]]}: {err.field}: {err.message}"
            )
        levels.append(
            Level(k, point, dataclasses.replace(sc, name=f"{header.name}-{k:03d}", source=str(base_path)))
        )
    return Sweep(
        name=header.name,
        description=header.description,
        source=source,
        base=base,
        policies=tuple(policies),
        episodes=header.episodes,
        threshold=header.threshold,
        combine=header.combine,
        fields=tuple(fields),
        values=tuple(values),
        levels=tuple(levels),
    )


def load_sweep(path: str | Path) -> Sweep:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ScenarioError(str(p), None, "", f"cannot read the file: {err}") from None
    return parse_sweep(text, str(p))


def expand_sweeps(paths: list[str]) -> list[Path]:
    """Sweep files and folders of them (``*.yaml``, sorted; sub-folders such as ``base/`` are not read)."""
    files: list[Path] = []
    for item in paths:
        p = Path(item)
        if p.is_dir():
            found = sorted(p.glob("*.yaml"))
            if not found:
                raise ScenarioError(str(p), None, "", "no *.yaml sweep files in this folder")
            files += found
        elif p.is_file():
            files.append(p)
        else:
            raise ScenarioError(str(p), None, "", "no such sweep file or folder")
    return files


# ---- running -----------------------------------------------------------------------------------


def sweep_tasks(
    sw: Sweep, policies: list[str], episodes: int | None, policy_args: dict[str, dict[str, Any]]
) -> tuple[list[EpisodeTask], dict[str, str]]:
    """The episode tasks of a sweep, and the policies that cannot start (with the reason)."""
    tasks, not_run = [], {}
    n = episodes or sw.episodes
    for pol in policies:
        # Whether a policy can start depends on its arguments, the same at every value: check once
        # (a learned policy loads its checkpoint to check it).
        problem = policy_start_problem(cell_scenario(sw.levels[0].scenario, pol, policy_args, n), pol)
        if problem is not None:
            not_run[pol] = problem
            continue
        for level in sw.levels:
            sc = cell_scenario(level.scenario, pol, policy_args, n)
            tasks += [
                EpisodeTask(f"L{level.index:03d}__{pol}__{i:04d}", sc, pol, i, {"level": level.index})
                for i in range(sc.episodes)
            ]
    return tasks, not_run


def run_sweep(
    sw: Sweep,
    *,
    out: Path,
    policies: list[str] | None = None,
    episodes: int | None = None,
    policy_args: dict[str, dict[str, Any]] | None = None,
    workers: int = 1,
    ray_address: str | None = None,
    on_done: Callable[[dict[str, Any]], None] | None = None,
    runner: Callable[[EpisodeTask], dict[str, Any]] = run_episode,
) -> dict[str, Any]:
    """Run (or resume) ``sw`` into ``out``: sweep.json, sweep.csv, sweep.md, sweep.png."""
    pols = list(policies or sw.policies)
    tasks, not_run = sweep_tasks(sw, pols, episodes, policy_args or {})
    for pol, why in not_run.items():
        log.warning("%s: %s not run: %s", sw.name, pol, why)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    records = run_tasks(
        tasks, out=out, workers=workers, ray_address=ray_address, on_done=on_done, runner=runner
    )
    points = []
    for pol in pols:
        if pol in not_run:
            continue
        for level in sw.levels:
            recs = sorted(
                (r for r in records if r["policy"] == pol and r["labels"]["level"] == level.index),
                key=lambda r: r["index"],
            )
            points.append(
                {
                    "level": level.index,
                    "values": dict(zip(sw.fields, level.values, strict=True)),
                    "policy": pol,
                    **summarize(recs),
                }
            )
    result = {
        "sweep": sw.name,
        "description": sw.description,
        "file": sw.source,
        "base": sw.base.source,
        "fields": list(sw.fields),
        "combine": sw.combine,
        "threshold": sw.threshold,
        "episodes_per_point": episodes or sw.episodes or sw.base.episodes,
        "interval": "Wilson score, 95 %",
        "policies": pols,
        "not_run": not_run,
        "points": points,
        "envelopes": envelopes(sw, points),
    }
    (out / "sweep.json").write_text(json.dumps(result, indent=1, allow_nan=False))
    write_csv(out / "sweep.csv", sw, points)
    (out / "sweep.md").write_text(render_markdown(result))
    plot_curves(out / "sweep.png", sw, result)
    return result


def _envelope_along(ok: Callable[[dict[str, Any]], bool], pts: list[dict]) -> int | None:
    """Index (into ``pts``) of the last point up to which every point is ``ok``; None if the first is not."""
    last = None
    for k, p in enumerate(pts):
        if not ok(p):
            break
        last = k
    return last


def envelopes(sw: Sweep, points: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per policy (and per value of the second parameter with ``grid``): see the module docstring."""
    out = []
    t = sw.threshold
    for pol in dict.fromkeys(p["policy"] for p in points):
        pts = [p for p in points if p["policy"] == pol]
        groups: dict[Any, list[dict]] = {}
        for p in pts:
            key = p["values"][sw.fields[1]] if sw.combine == "grid" and len(sw.fields) == 2 else None
            groups.setdefault(key, []).append(p)
        for key, row in groups.items():

            def at(k: int | None, row=row) -> dict[str, float] | None:
                return None if k is None else row[k]["values"]

            est = _envelope_along(lambda p: p["success_rate"] >= t - 1e-12, row)
            lo = _envelope_along(lambda p: p["success_rate_wilson95"][0] >= t - 1e-12, row)
            hi = _envelope_along(lambda p: p["success_rate_wilson95"][1] >= t - 1e-12, row)
            first_fail = next((p["values"] for p in row if p["success_rate"] < t - 1e-12), None)
            entry = {
                "policy": pol,
                "envelope": at(est),
                "envelope_ci95": {"lower": at(lo), "upper": at(hi)},
                "first_below_threshold": first_fail,
                "fails_at_last_value": row[-1]["successes"] == 0,
            }
            if key is not None:
                entry["at"] = {sw.fields[1]: key}
            out.append(entry)
    return out


def write_csv(path: Path, sw: Sweep, points: list[dict[str, Any]]) -> Path:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "level",
                *sw.fields,
                "policy",
                "episodes",
                "successes",
                "success_rate",
                "wilson95_lo",
                "wilson95_hi",
                "position_error_median_m",
                "position_error_max_m",
                "heading_error_median_deg",
                "heading_error_max_deg",
                "failures",
            ]
        )
        for p in points:
            pos, yaw = p["final_position_error_m"], p["final_heading_error_deg"]
            w.writerow(
                [
                    p["level"],
                    *p["values"].values(),
                    p["policy"],
                    p["episodes"],
                    p["successes"],
                    p["success_rate"],
                    *p["success_rate_wilson95"],
                    pos["median"],
                    pos["max"],
                    yaw["median"],
                    yaw["max"],
                    ";".join(f"{k}:{v}" for k, v in p["failures"].items()),
                ]
            )
    return path


def _vals(v: dict[str, float] | None) -> str:
    return "none" if v is None else ", ".join(f"{k.split('.')[-1]} {x:g}" for k, x in v.items())


def envelope_rows(result: dict[str, Any]) -> list[str]:
    rows = []
    for e in result["envelopes"]:
        at = f" ({_vals(e['at'])})" if "at" in e else ""
        ci = e["envelope_ci95"]
        rows.append(
            f"| {result['sweep']} | {e['policy']}{at} | {_vals(e['envelope'])} | "
            f"{_vals(ci['lower'])} .. {_vals(ci['upper'])} | {_vals(e['first_below_threshold'])} | "
            f"{result['episodes_per_point']} |"
        )
    for pol, why in result["not_run"].items():
        rows.append(f"| {result['sweep']} | {pol} | not run: {why} | | | |")
    return rows


ENVELOPE_HEADER = [
    "| sweep | policy | envelope (last value with success >= threshold) | 95 % interval (Wilson) | "
    "first value below | episodes per point |",
    "|---|---|---|---|---|---|",
]


def render_markdown(result: dict[str, Any]) -> str:
    lines = [f"# Sweep {result['sweep']}", "", result["description"] or "", ""]
    lines.append(
        f"Base `{result['base']}`; {', '.join(f'`{f}`' for f in result['fields'])} ({result['combine']}); "
        f"{result['episodes_per_point']} episode(s) per value and policy, the same seeds everywhere; "
        f"threshold {result['threshold']:g}."
    )
    lines += ["", *ENVELOPE_HEADER, *envelope_rows(result), ""]
    lines += [
        "| " + " | ".join(f.split(".")[-1] for f in result["fields"]) + " | policy | docked | rate (95 %) | "
        "median error | failures |",
        "|---" * (len(result["fields"]) + 5) + "|",
    ]
    for p in result["points"]:
        lo, hi = p["success_rate_wilson95"]
        pos, yaw = p["final_position_error_m"]["median"], p["final_heading_error_deg"]["median"]
        err = "-" if pos is None else f"{100 * pos:.1f} cm / {yaw:.1f} deg"
        fails = ", ".join(f"{k} x{v}" for k, v in p["failures"].items())
        lines.append(
            "| "
            + " | ".join(f"{v:g}" for v in p["values"].values())
            + f" | {p['policy']} | {p['successes']}/{p['episodes']} | {p['success_rate']:.0%} "
            f"({lo:.0%}-{hi:.0%}) | {err} | {fails} |"
        )
    return "\n".join(lines) + "\n"


def plot_curves(path: Path, sw: Sweep, result: dict[str, Any]) -> Path:
    """Success rate against the (first) parameter, one curve per policy, Wilson 95 % bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    x_field = sw.fields[0]
    for pol in result["policies"]:
        pts = [p for p in result["points"] if p["policy"] == pol]
        if not pts:
            continue
        groups: dict[Any, list[dict]] = {}
        for p in pts:
            key = p["values"][sw.fields[1]] if sw.combine == "grid" and len(sw.fields) == 2 else None
            groups.setdefault(key, []).append(p)
        for key, row in groups.items():
            xs = [p["values"][x_field] for p in row]
            ys = [p["success_rate"] for p in row]
            lo = [y - p["success_rate_wilson95"][0] for y, p in zip(ys, row, strict=True)]
            hi = [p["success_rate_wilson95"][1] - y for y, p in zip(ys, row, strict=True)]
            label = pol if key is None else f"{pol}, {sw.fields[1].split('.')[-1]} {key:g}"
            ax.errorbar(xs, ys, yerr=[lo, hi], marker="o", capsize=3, label=label)
    ax.axhline(sw.threshold, color="grey", linestyle="--", linewidth=1, label=f"threshold {sw.threshold:g}")
    if sw.combine == "zip" and len(sw.fields) == 2:
        ax.set_xticks(list(sw.values[0]), [f"{a:g}\n{b:g}" for a, b in zip(*sw.values, strict=True)])
        ax.set_xlabel(f"{sw.fields[0]}\n{sw.fields[1]}")
    else:
        ax.set_xlabel(x_field)
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("success rate (Wilson 95 % bars)")
    ax.set_title(f"{sw.name}: {result['episodes_per_point']} episode(s) per point")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def combined_markdown(results: list[dict[str, Any]], command: str) -> str:
    """One envelope table over several sweeps (``--markdown FILE``)."""
    lines = [
        "# Robustness envelopes",
        "",
        f"Generated by `{command}`. The envelope is the last value, in order of severity, up to which a "
        "policy's success rate stays at or above the threshold; the interval is that envelope computed "
        "from each value's Wilson 95 % bounds. Small episode counts give wide intervals: read the "
        "counts before the envelope.",
        "",
        *ENVELOPE_HEADER,
    ]
    for r in results:
        lines += envelope_rows(r)
    return "\n".join(lines) + "\n"
