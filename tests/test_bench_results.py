"""The results page: ``cosim bench --json`` output (hand-made, of the shape ``run_bench`` emits)
rendered as Markdown with every figure, its baseline, ratio, goal and verdict, the command and
the machine; bad input exits 2 naming the file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cosim.bench import WHATS, figure
from cosim.bench import results as br


def _fig(name, value, unit, baseline, baseline_name, ratio=None, goal=None, met=None):
    # Hand-made, as the JSON on disk holds it; its keys are checked against figure()'s below.
    if ratio is None and baseline:
        ratio = value / baseline
    return {
        "name": name,
        "value": value,
        "unit": unit,
        "baseline": baseline,
        "baseline_name": baseline_name,
        "ratio": ratio,
        "goal": goal,
        "met": met,
    }


TRANSPORT = {
    "quick": False,
    "cpu_count": 2,
    "sections": {
        "transport": {
            "figures": [
                _fig(
                    "pair_latency",
                    1.84,
                    "ms",
                    1.45,
                    "raw zenoh put/subscriber",
                    goal="ratio <= 1.3",
                    met=True,
                ),
                _fig(
                    "lockstep_ticks_per_s",
                    527.4,
                    "ticks/s",
                    866.0,
                    "raw ping-pong | 5 responders",
                    goal=">= 1000",
                    met=False,
                ),
            ],
            "detail": {"messages": {"n": 200}},
            "bench_wall_s": 83.25,
        }
    },
}

ALL = {
    "quick": True,
    "cpu_count": 16,
    "sections": {
        "run": {
            "figures": [
                _fig("run_realtime_factor", 0.7, "sim s / wall s", 1.0, "realtime", goal=">= 0.5", met=True),
                _fig(
                    "recorder_overhead",
                    1.44,
                    "wall s per sim s",
                    1.38,
                    "same episode without the recorder",
                    ratio=1.04,
                ),
            ],
            "bench_wall_s": 120.0,
        },
        "dataset": {
            "figures": [],
            "skipped": "cosim.bench.dataset is not available (x)",
            "bench_wall_s": 0.0,
        },
        "policy": {"figures": [], "error": "RuntimeError: no torch", "bench_wall_s": 0.1},
        "world": {
            "figures": [
                _fig(
                    "dataset_projection_10k_on_2_cores",
                    3.4,
                    "h",
                    None,
                    "none (projection)",
                    goal="<= 2 h",
                    met=False,
                ),
                _fig("world_step_living_room", 12345.6, "steps/s", 13000.0, "bare mj_step", ratio=0.9497),
            ],
        },
    },
}


def test_hand_made_figures_have_the_shape_of_cosim_bench():
    assert set(_fig("x", 1.0, "u", 2.0, "b")) == set(figure("x", 1.0, "u", 2.0, "b")) == set(br.FIGURE_KEYS)
    assert set(ALL["sections"]) <= set(WHATS)


def _write(tmp_path: Path, name: str, data: dict, log_lines: str = "") -> Path:
    p = tmp_path / name
    p.write_text(log_lines + json.dumps(data) + "\n")
    return p


def test_page_has_every_figure_with_baseline_ratio_goal_and_verdict(tmp_path):
    a = _write(tmp_path, "transport.json", TRANSPORT)
    b = _write(tmp_path, "all.json", ALL, log_lines="INFO cosim.bench: bench run ...\n")
    out = tmp_path / "docs" / "results.md"
    assert br.main([str(a), str(b), "--out", str(out), "--machine", "2-core VM, shared"]) == 0
    page = out.read_text()
    assert page.startswith("# Benchmark results\n")
    assert f"`python -m cosim.bench.results {a} {b} --out {out}`" in page
    # one row per figure: value, unit, baseline, what it is, ratio, goal, verdict
    assert (
        "| `pair_latency` | 1.84 | ms | 1.45 | raw zenoh put/subscriber | 1.27 | ratio <= 1.3 | yes |" in page
    )
    assert (
        "| `lockstep_ticks_per_s` | 527.4 | ticks/s | 866.0 | raw ping-pong \\| 5 responders | 0.61 "
        "| >= 1000 | **no** |" in page
    )
    assert (
        "| `recorder_overhead` | 1.44 | wall s per sim s | 1.38 | same episode without the recorder "
        "| 1.04 | – | – |" in page
    )
    assert (
        "| `dataset_projection_10k_on_2_cores` | 3.4 | h | – | none (projection) | – | <= 2 h | **no** |"
        in page
    )
    assert "| `world_step_living_room` | 12,346 | steps/s | 13,000 | bare mj_step | 0.95 | – | – |" in page
    # the command that reproduces each input, and the machine
    assert "- command: `cosim bench transport --json`" in page
    assert "- command: `cosim bench all --quick --json`" in page
    assert "- machine: 2-core VM, shared; 2 CPUs (os.cpu_count)" in page
    assert "- machine: 2-core VM, shared; 16 CPUs (os.cpu_count)" in page
    # sections that failed or could not run say so; the summary counts goals
    assert "The section failed: RuntimeError: no torch" in page
    assert "Not run: cosim.bench.dataset is not available (x)" in page
    assert "Goals met: 2; missed: 2 (lockstep_ticks_per_s, dataset_projection_10k_on_2_cores)." in page
    assert page.index("### transport") < page.index("### run") < page.index("### dataset")
    # the same inputs give the same page
    assert (
        br.render(
            [(str(a), br.load_bench(a)), (str(b), br.load_bench(b))],
            machine="2-core VM, shared",
            out_name=str(out),
        )
        == page
    )


def test_numbers_are_formatted_for_reading():
    assert [
        br.fmt_number(x) for x in (0, 0.0, 0.00123, 0.0123, 1.234, 12.34, 123.4, 1234.5, 7, None, "x")
    ] == ["0", "0", "1.23e-03", "0.0123", "1.23", "12.3", "123.4", "1,234", "7", "–", "–"]
    assert br.fmt_number(float("nan")) == "–" and br.fmt_ratio(float("inf")) == "–"
    assert br.fmt_ratio(1.2345) == "1.23" and br.fmt_ratio(None) == "–" and br.fmt_ratio(True) == "–"


def test_recorded_command_and_machine_are_used_when_present():
    data = {**TRANSPORT, "command": "cosim bench transport --json", "machine": {"cpu": "EPYC 7B13"}}
    assert br.command_of(data) == "cosim bench transport --json"
    assert br.machine_of(data) == "cpu: EPYC 7B13; 2 CPUs (os.cpu_count)"
    assert br.machine_of({"sections": {}}) == "not recorded"


def test_stdout_by_default(tmp_path, capsys):
    a = _write(tmp_path, "t.json", TRANSPORT)
    assert br.main([str(a)]) == 0
    assert "| `pair_latency` |" in capsys.readouterr().out


@pytest.mark.parametrize(
    "content, why",
    [
        ("not json at all\n", "no JSON object"),
        ("[1, 2]\n", "no JSON object"),
        ('{"quick": false}\n', "no 'sections' mapping"),
        ('{"sections": {"run": []}}\n', "section 'run' is not a JSON object"),
        ('{"sections": {"run": {"figures": {}}}}\n', "'figures' is not a list"),
        ('{"sections": {"run": {"figures": [{"value": 1}]}}}\n', "figure 0 has no name and value"),
    ],
)
def test_bad_input_exits_2_naming_the_file(tmp_path, capsys, content, why):
    p = tmp_path / "bad.json"
    p.write_text(content)
    assert br.main([str(p), "--out", str(tmp_path / "r.md")]) == 2
    err = capsys.readouterr().err
    assert str(p) in err and why in err
    assert not (tmp_path / "r.md").exists()


def test_missing_file_exits_2(tmp_path, capsys):
    assert br.main([str(tmp_path / "nope.json")]) == 2
    assert "nope.json: cannot read" in capsys.readouterr().err


def test_every_option_has_a_help_string():
    for action in br.build_parser()._actions:
        assert action.help, action.dest


README = """# project

Intro.

## Results

<!-- bench-results:begin (generated by python -m cosim.bench.results --readme) -->
stale table
<!-- bench-results:end -->

## Next section
kept
"""


def test_readme_block_holds_every_goal_figure_and_nothing_else_changes(tmp_path):
    a = _write(tmp_path, "transport.json", TRANSPORT)
    b = _write(tmp_path, "all.json", ALL)
    readme = tmp_path / "README.md"
    readme.write_text(README)
    out = tmp_path / "results.md"
    assert br.main([str(a), str(b), "--out", str(out), "--readme", str(readme)]) == 0
    text = readme.read_text()
    head, rest = text.split(br.README_BEGIN)
    block, tail = rest.split(br.README_END)
    assert head == README.split(br.README_BEGIN)[0] and tail == README.split(br.README_END)[1]
    assert "stale table" not in block
    assert (
        "| `pair_latency` | 1.84 ms | 1.45 (raw zenoh put/subscriber) | 1.27 | ratio <= 1.3 | yes |" in block
    )
    assert "| `dataset_projection_10k_on_2_cores` | 3.4 h | – | – | <= 2 h | **no** |" in block
    assert "recorder_overhead" not in block and "world_step_living_room" not in block  # no goal
    assert "Goals met: 2; missed: 2." in block and str(out) in block
    # regenerating from the same inputs leaves the file as it is
    assert br.main([str(a), str(b), "--out", str(out), "--readme", str(readme)]) == 0
    assert readme.read_text() == text


@pytest.mark.parametrize("text", ["# no markers\n", README.replace(br.README_END, ""), README + README])
def test_readme_without_one_pair_of_markers_exits_2_and_is_left_alone(tmp_path, capsys, text):
    a = _write(tmp_path, "transport.json", TRANSPORT)
    readme = tmp_path / "README.md"
    readme.write_text(text)
    out = tmp_path / "results.md"
    assert br.main([str(a), "--out", str(out), "--readme", str(readme)]) == 2
    assert str(readme) in capsys.readouterr().err
    assert readme.read_text() == text and not out.exists()
