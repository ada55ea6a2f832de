"""The results page: ``cosim bench --json`` output rendered as Markdown tables.

    cosim bench all --json > bench.json
    python -m cosim.bench.results bench.json [more.json ...] --out docs/results.md [--readme README.md]

Each input is what ``cosim bench WHAT --json`` prints (:func:`cosim.bench.run_bench`):
``{"quick", "cpu_count", "sections": {name: {"figures": [...], "detail": {...}, "bench_wall_s"}}}``
with every figure as :class:`cosim.bench.figures.Figure` gives it (value, unit, baseline and what the
baseline is, ratio, goal, met). A section that failed carries ``error``, one that could not run
``skipped``. The page gives, per input, the command that reproduces it and what is known of the
machine, then one table per section with every figure beside its baseline, and a summary of the
goals met and missed. The page is generated: regenerate it instead of editing it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from cosim.bench.figures import FIGURE_KEYS  # noqa: F401 (re-exported: the keys of a figure)

DEFAULT_TITLE = "Benchmark results"


class BenchResultsError(ValueError):
    """An input that is not ``cosim bench --json`` output; the message names the file."""


def load_bench(path: str | Path) -> dict[str, Any]:
    """Read one ``cosim bench --json`` output: the whole file as JSON, or else its last JSON line.

    (``cosim bench --json > FILE`` writes one line; a file with log lines before it still reads.)
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise BenchResultsError(f"{p}: cannot read: {err}") from None
    data: Any = None
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        for line in reversed(text.splitlines()):
            line = line.strip()
            if line.startswith("{"):
                try:
                    data = json.loads(line)
                    break
                except json.JSONDecodeError:
                    continue
    if not isinstance(data, dict):
        raise BenchResultsError(f"{p}: no JSON object (expected the output of `cosim bench --json`)")
    sections = data.get("sections")
    if not isinstance(sections, dict) or not sections:
        raise BenchResultsError(f"{p}: no 'sections' mapping (expected the output of `cosim bench --json`)")
    for name, sec in sections.items():
        if not isinstance(sec, dict):
            raise BenchResultsError(f"{p}: section {name!r} is not a JSON object")
        figures = sec.get("figures", [])
        if not isinstance(figures, list):
            raise BenchResultsError(f"{p}: section {name!r}: 'figures' is not a list")
        for i, fig in enumerate(figures):
            if not isinstance(fig, dict) or "name" not in fig or "value" not in fig:
                raise BenchResultsError(f"{p}: section {name!r}: figure {i} has no name and value")
    return data


def command_of(result: Mapping[str, Any]) -> str:
    """The ``cosim bench`` command that produces ``result`` (or the ``command`` it records)."""
    recorded = result.get("command")
    if isinstance(recorded, str) and recorded:
        return recorded
    names = list(result.get("sections", {}))
    what = names[0] if len(names) == 1 else "all"
    return f"cosim bench {what}{' --quick' if result.get('quick') else ''} --json"


def machine_of(result: Mapping[str, Any], machine: str | None = None) -> str:
    """What is known of the machine: ``machine`` (from the command line), the JSON's ``machine``
    mapping if it has one, and its CPU count."""
    parts = []
    if machine:
        parts.append(machine)
    info = result.get("machine")
    if isinstance(info, Mapping):
        parts += [f"{k}: {v}" for k, v in info.items()]
    elif isinstance(info, str) and info:
        parts.append(info)
    if result.get("cpu_count") is not None:
        parts.append(f"{result['cpu_count']} CPUs (os.cpu_count)")
    return "; ".join(parts) or "not recorded"


def fmt_number(x: Any) -> str:
    """A figure's number for a table: thousands separated, about three significant digits."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return "–"
    if isinstance(x, int):
        return f"{x:,}"
    if not math.isfinite(x):
        return "–"
    a = abs(x)
    if a == 0:
        return "0"
    if a >= 1000:
        return f"{x:,.0f}"
    if a >= 100:
        return f"{x:.1f}"
    if a >= 0.01:
        return f"{x:.3g}"
    return f"{x:.2e}"


def fmt_ratio(x: Any) -> str:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        return "–"
    return f"{x:.2f}" if abs(x) < 1000 else fmt_number(float(x))


def fmt_met(met: Any) -> str:
    if met is True:
        return "yes"
    if met is False:
        return "**no**"
    return "–"


def _cell(x: Any) -> str:
    text = "–" if x is None or x == "" else str(x)
    return text.replace("\n", " ").replace("|", "\\|")


def figure_row(fig: Mapping[str, Any]) -> str:
    cells = (
        f"`{fig.get('name')}`",
        fmt_number(fig.get("value")),
        fig.get("unit"),
        fmt_number(fig.get("baseline")),
        fig.get("baseline_name"),
        fmt_ratio(fig.get("ratio")),
        fig.get("goal"),
        fmt_met(fig.get("met")),
    )
    return "| " + " | ".join(_cell(c) for c in cells) + " |"


TABLE_HEAD = (
    "| figure | value | unit | baseline | baseline is | ratio | goal | met |",
    "|---|---:|---|---:|---|---:|---|:-:|",
)


def _goal_figures(results: Sequence[tuple[str, Mapping[str, Any]]]) -> tuple[list[str], list[str]]:
    met, missed = [], []
    for _, result in results:
        for sec in result["sections"].values():
            for fig in sec.get("figures", []):
                if fig.get("met") is True:
                    met.append(str(fig["name"]))
                elif fig.get("met") is False:
                    missed.append(str(fig["name"]))
    return met, missed


def render(
    results: Sequence[tuple[str, Mapping[str, Any]]],
    *,
    machine: str | None = None,
    title: str = DEFAULT_TITLE,
    out_name: str | None = "docs/results.md",
) -> str:
    """The Markdown page for ``results``: (label, loaded JSON) pairs, label = the input file;
    ``out_name`` is the ``--out`` shown in the command that regenerates the page."""
    files = " ".join(label for label, _ in results)
    out_opt = f" --out {out_name}" if out_name else ""
    lines = [
        f"# {title}",
        "",
        f"Generated by `python -m cosim.bench.results {files}{out_opt}` from the output of",
        "`cosim bench ... --json`; regenerate it rather than edit it. Each figure stands beside its",
        "baseline, measured in the same run on the same machine; the ratio is value / baseline unless",
        "the benchmark defines it otherwise. Absolute numbers depend on the machine and its load: compare",
        "ratios, and figures only between rows of one run.",
        "",
    ]
    met, missed = _goal_figures(results)
    lines.append(
        f"Goals met: {len(met)}; missed: {len(missed)}" + (f" ({', '.join(missed)})." if missed else ".")
    )
    for label, result in results:
        lines += [
            "",
            f"## `{label}`",
            "",
            f"- command: `{command_of(result)}`",
            f"- machine: {machine_of(result, machine)}",
        ]
        if result.get("quick"):
            lines.append("- `--quick`: fewer repetitions, so the figures are noisier")
        for name, sec in result["sections"].items():
            lines += ["", f"### {name}", ""]
            took = sec.get("bench_wall_s")
            if isinstance(took, (int, float)) and not isinstance(took, bool) and math.isfinite(took):
                lines += [f"Section wall time {fmt_number(float(took))} s.", ""]
            if sec.get("error"):
                lines += [f"The section failed: {_cell(sec['error'])}", ""]
            if sec.get("skipped"):
                lines += [f"Not run: {_cell(sec['skipped'])}", ""]
            figures = sec.get("figures", [])
            if figures:
                lines += [*TABLE_HEAD, *(figure_row(f) for f in figures)]
            elif not (sec.get("error") or sec.get("skipped")):
                lines.append("No figures.")
            while lines and lines[-1] == "":
                lines.pop()
    return "\n".join(lines) + "\n"


README_BEGIN = "<!-- bench-results:begin (generated by python -m cosim.bench.results --readme) -->"
README_END = "<!-- bench-results:end -->"


def render_summary(results: Sequence[tuple[str, Mapping[str, Any]]], *, page: str | None) -> str:
    """The goal-bearing figures of ``results`` as one table (figure, value, baseline, ratio, goal,
    verdict), for the README; ``page`` is where every figure is (the ``--out`` file)."""
    files = " ".join(label for label, _ in results)
    out_opt = f" --out {page}" if page else ""
    lines = [
        f"Generated by `python -m cosim.bench.results {files}{out_opt} --readme README.md`; every"
        + (
            f" figure with its section and machine in `{page}`."
            if page
            else " figure with its section and machine on the results page."
        ),
        "",
        "| figure | value | baseline | ratio | goal | met |",
        "|---|---:|---:|---:|---|:-:|",
    ]
    for _, result in results:
        for sec in result["sections"].values():
            for fig in sec.get("figures", []):
                if fig.get("met") is None:
                    continue
                unit = _cell(fig.get("unit"))
                value = f"{fmt_number(fig.get('value'))} {unit}"
                base = fig.get("baseline")
                base_cell = "–" if base is None else f"{fmt_number(base)} ({_cell(fig.get('baseline_name'))})"
                cells = (
                    f"`{fig['name']}`",
                    value,
                    base_cell,
                    fmt_ratio(fig.get("ratio")),
                    _cell(fig.get("goal")),
                )
                lines.append("| " + " | ".join(cells) + f" | {fmt_met(fig.get('met'))} |")
    met, missed = _goal_figures(results)
    lines += ["", f"Goals met: {len(met)}; missed: {len(missed)}."]
    return "\n".join(lines) + "\n"


def replace_readme_block(text: str, block: str, name: str = "README") -> str:
    """``text`` with what stands between :data:`README_BEGIN` and :data:`README_END` replaced by
    ``block``; a file without both markers, in that order and once each, is a
    :class:`BenchResultsError` naming it."""
    if (
        text.count(README_BEGIN) != 1
        or text.count(README_END) != 1
        or text.index(README_BEGIN) > text.index(README_END)
    ):
        raise BenchResultsError(
            f"{name}: needs one line {README_BEGIN!r} and, after it, one line {README_END!r} around the "
            "generated results table"
        )
    head, rest = text.split(README_BEGIN, 1)
    _, tail = rest.split(README_END, 1)
    return f"{head}{README_BEGIN}\n{block}{README_END}{tail}"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m cosim.bench.results",
        description="Render `cosim bench ... --json` output as a Markdown results page.",
    )
    p.add_argument(
        "files",
        nargs="+",
        metavar="FILE.json",
        help="output of `cosim bench WHAT --json > FILE.json`, one or more; rendered in the order given",
    )
    p.add_argument(
        "--out",
        default="-",
        help="Markdown file to write, e.g. docs/results.md (default: -, standard output)",
    )
    p.add_argument(
        "--machine",
        default=None,
        help="a description of the machine the benchmarks ran on (CPU model, cores, GPU, load), "
        "shown with every input beside the CPU count the JSON records",
    )
    p.add_argument("--title", default=DEFAULT_TITLE, help=f"heading of the page (default: {DEFAULT_TITLE})")
    p.add_argument(
        "--readme",
        default=None,
        metavar="FILE",
        help="also write the table of figures that have a goal into FILE (e.g. README.md), between "
        "its bench-results begin and end marker lines; the rest of FILE is kept",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        results = [(str(f), load_bench(f)) for f in args.files]
    except BenchResultsError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out_name = None if args.out == "-" else args.out
    text = render(results, machine=args.machine, title=args.title, out_name=out_name)
    if args.readme is not None:
        readme = Path(args.readme)
        try:
            before = readme.read_text(encoding="utf-8")
            after = replace_readme_block(before, render_summary(results, page=out_name), str(readme))
        except (OSError, UnicodeDecodeError) as err:
            print(f"error: {readme}: cannot read: {err}", file=sys.stderr)
            return 2
        except BenchResultsError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
    if args.out == "-":
        sys.stdout.write(text)
    else:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text, encoding="utf-8")
    if args.readme is not None:
        readme.write_text(after, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
