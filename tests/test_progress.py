"""Progress on a terminal: a bar with episodes done / total, docked, elapsed and ETA when stderr is a
terminal; nothing at all with --json or when stderr is a file or pipe."""

from __future__ import annotations

import io
import json
import sys

import pytest

from cosim import cli
from cosim.run import command as run_cmd
from cosim.run.progress import EpisodeProgress, _terminal_size, progress_wanted
from cosim.run.report import EpisodeResult, RunReport


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


class Closed(io.StringIO):
    def isatty(self) -> bool:
        raise ValueError("I/O operation on closed file")


def test_the_rule_terminal_and_not_json():
    assert progress_wanted(Terminal(), json_mode=False)
    assert not progress_wanted(Terminal(), json_mode=True)
    assert not progress_wanted(io.StringIO(), json_mode=False)  # a file or pipe
    assert not progress_wanted(Closed(), json_mode=False)
    assert not progress_wanted(None, json_mode=False)


def test_bar_counts_done_and_docked_from_the_results_file(tmp_path):
    results = tmp_path / "episodes.jsonl"
    out = Terminal()
    with EpisodeProgress(3, enabled=True, stream=out, desc="nominal") as bar:
        bar.follow(results)  # not written yet
        assert bar.done == 0
        results.write_text(json.dumps({"index": 0, "success": True}) + "\n" + '{"index": 1, "succ')
        bar.follow(results)  # the half-written line waits
        assert (bar.done, bar.docked) == (1, 1)
        with open(results, "a") as fh:
            fh.write('ess": false}\n')
        bar.follow(results)
        assert (bar.done, bar.docked) == (2, 1)
    text = out.getvalue()
    assert "nominal: " in text and "2/3 episodes" in text and "docked 1/2" in text
    assert "elapsed" in text and "ETA" in text


def test_in_process_results_are_counted_once():
    with EpisodeProgress(2, enabled=True, stream=Terminal()) as bar:
        results: list[dict] = []
        bar.update_from(results)
        results.append({"success": False})
        bar.update_from(results)
        bar.update_from(results)
        results.append({"success": True})
        bar.update_from(results)
        assert (bar.done, bar.docked) == (2, 1)
        bar.start_source()  # the next scenario of a suite starts its own list
        bar.update_from([{"success": True}])
        assert (bar.done, bar.docked) == (3, 2)


def test_disabled_bar_writes_nothing(tmp_path):
    results = tmp_path / "episodes.jsonl"
    results.write_text('{"success": true}\n')
    out = Terminal()
    with EpisodeProgress(1, enabled=False, stream=out) as bar:
        bar.follow(results)
        bar.update_from([{"success": True}])
        bar.set_description("x")
    assert out.getvalue() == ""


def _fake_run(sc, *, progress, out_dir, **_):
    """Stands in for a run: two episodes finish, one docks."""
    progress.update_from([{"success": True}, {"success": False}])
    eps = [
        EpisodeResult(i, i, ok, 0.01, 1.0, 10.0, 2.0, failure=None if ok else "timeout")
        for i, ok in ((0, True), (1, False))
    ]
    return RunReport.build(
        scenario=sc.name,
        policy="expert",
        seed=0,
        mode="lockstep",
        episodes=eps,
        criteria=None,
        wall_time_s=1.0,
    )


@pytest.mark.parametrize(
    ("stderr", "extra_args", "bar_shown"),
    [(Terminal, [], True), (Terminal, ["--json"], False), (io.StringIO, [], False)],
)
def test_cosim_run_shows_the_bar_only_on_a_terminal_without_json(
    tmp_path, monkeypatch, capsys, stderr, extra_args, bar_shown
):
    scenario = tmp_path / "s.yaml"
    scenario.write_text("name: s\nepisodes: 2\n")
    err = stderr()
    monkeypatch.setattr(run_cmd, "run_scenario", _fake_run)
    monkeypatch.setattr(sys, "stderr", err)
    code = cli.main(["run", str(scenario), "--out", str(tmp_path / "run"), *extra_args])
    assert code == 1  # one of two episodes failed against the default criteria
    assert ("2/2 episodes" in err.getvalue() and "docked 1/2" in err.getvalue()) is bar_shown
    if not bar_shown:
        assert "episodes" not in err.getvalue()
    if extra_args:
        last = capsys.readouterr().out.strip().splitlines()[-1]
        assert json.loads(last)["scenario"] == "s"  # --json output unchanged: the report is the last line


def test_cosim_suite_has_one_bar_over_every_scenario(tmp_path, monkeypatch, capsys):
    for name in ("a", "b"):
        (tmp_path / f"{name}.yaml").write_text(f"name: {name}\nepisodes: 2\n")
    err = Terminal()
    monkeypatch.setattr(run_cmd, "run_scenario", _fake_run)
    monkeypatch.setattr(sys, "stderr", err)
    assert cli.main(["suite", str(tmp_path), "--out", str(tmp_path / "runs")]) == 1
    assert "4/4 episodes" in err.getvalue() and "docked 2/4" in err.getvalue()
    out = capsys.readouterr().out
    assert "a: FAIL" in out and "b: FAIL" in out


def test_a_terminal_without_a_size_still_gets_a_visible_bar():
    # a pty that reports 0 x 0 (or no terminal at all) falls back to 120 x 24, where tqdm would hide it
    assert _terminal_size(io.StringIO()) == (120, 24)
    assert _terminal_size(None) == (120, 24)
