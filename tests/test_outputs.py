"""No run destroys another's files: every command's --out is checked before any work."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import pytest

from bridge.outputs import OutputError, output_dir, output_file, output_root

ROOT = Path(__file__).resolve().parents[1]


def test_a_folder_output_must_be_new_empty_or_this_commands_own(tmp_path):
    assert output_dir(tmp_path / "new") == tmp_path / "new"
    (tmp_path / "empty").mkdir()
    output_dir(tmp_path / "empty")
    (tmp_path / "afile").write_text("x")
    with pytest.raises(OutputError, match="--out .*afile: is a file, not a folder"):
        output_dir(tmp_path / "afile")
    with pytest.raises(OutputError, match="afile is a file, not a folder"):
        output_dir(tmp_path / "afile" / "below" / "deeper")
    used = tmp_path / "used"
    used.mkdir()
    for name in ("report.json", "episodes.jsonl", "a.mcap", "b.mcap", "c.png"):
        (used / name).write_text("earlier")
    with pytest.raises(
        OutputError, match=r"already holds files \(a\.mcap, b\.mcap, c\.png, episodes\.jsonl and 1 more\)"
    ):
        output_dir(used)
    with pytest.raises(OutputError, match="resume.safetensors missing"):
        output_dir(used, resume_marker="resume.safetensors")
    (used / "resume.safetensors").write_text("x")
    output_dir(used, resume_marker="resume.safetensors")  # its own earlier run: continued
    (tmp_path / "locked").mkdir()
    (tmp_path / "locked" / ".cosim-run.lock").write_text("")
    output_dir(tmp_path / "locked")  # the advisory lock alone is no result


def test_a_file_output_may_be_rewritten_but_not_be_a_folder_or_under_a_file(tmp_path):
    (tmp_path / "t.md").write_text("old table")
    output_file(tmp_path / "t.md")
    with pytest.raises(OutputError, match="is a folder, not a file"):
        output_file(tmp_path)
    with pytest.raises(OutputError, match="t.md is a file, not a folder"):
        output_file(tmp_path / "t.md" / "x.md")
    output_root(tmp_path)  # a folder of recordings under their own names
    with pytest.raises(OutputError, match="is a file"):
        output_root(tmp_path / "t.md")


def test_an_unwritable_place_is_refused(tmp_path, monkeypatch):
    """(As root every folder is writable, so the refusal is driven through os.access.)"""
    real = os.access
    ro = tmp_path / "ro"
    ro.mkdir()
    monkeypatch.setattr(os, "access", lambda p, mode: False if Path(p) == ro else real(p, mode))
    for check in (output_dir, output_file, output_root):
        with pytest.raises(OutputError, match="ro is not writable"):
            check(ro / "sub")


def _out_commands(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()):
    """(command words, handler name) of every subcommand that takes --out."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _out_commands(sub, (*prefix, name))
    if any("--out" in a.option_strings for a in parser._actions):
        func = parser.get_default("func")
        yield prefix, getattr(func, "__name__", None)


def test_every_command_with_an_out_option_has_a_rule():
    from cosim.cli import OUT_RULES, build_parser

    found = list(_out_commands(build_parser()))
    assert len(found) >= 12
    missing = [" ".join(words) for words, func in found if func not in OUT_RULES]
    assert missing == [], f"commands whose --out is not checked: {missing}"


#: A command line per command with --out; what follows --out never runs, the check refuses first.
COMMANDS = {
    "run": ["run", "scenarios/nominal.yaml"],
    "suite": ["suite", "scenarios/ci"],
    "dataset generate": ["dataset", "generate", "--samples", "1"],
    "dataset labels": ["dataset", "labels", "nowhere"],
    "dataset render": ["dataset", "render", "nowhere"],
    "dataset compare-experts": ["dataset", "compare-experts", "--plans", "1"],
    "compare": ["compare", "--policies", "expert", "scenarios/nominal.yaml"],
    "check-plans": ["check-plans", "nowhere.mcap", "--policy", "marker"],
    "train": ["train", "--data", "nowhere", "--policy", "dvdp_compact"],
    "eval": ["eval", "--data", "nowhere", "--ckpt", "models/dvdp_compact.safetensors"],
    "bench soak": ["bench", "soak", "--episodes", "1"],
}
FILE_COMMANDS = {
    "tables": ["tables", "nowhere.json"],
    "dataset manifest": ["dataset", "manifest", "nowhere"],
    "ship": ["ship", "models/dvdp_compact.safetensors"],
}
ROOT_COMMANDS = {
    "sweep": ["sweep", "scenarios/sweeps/depth_noise.yaml"],
    "robot record": ["robot", "record", "--duration", "1"],
}


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_a_folder_holding_a_previous_result_is_never_written(name, tmp_path, capsys):
    from cosim.cli import main

    earlier = tmp_path / "earlier"
    earlier.mkdir()
    (earlier / "report.json").write_text('{"earlier": true}')
    before = sorted(p.name for p in earlier.iterdir())
    assert main([*COMMANDS[name], "--out", str(earlier)]) == 2
    err = capsys.readouterr().err
    assert "already holds files (report.json)" in err and "Traceback" not in err, err
    assert sorted(p.name for p in earlier.iterdir()) == before
    assert (earlier / "report.json").read_text() == '{"earlier": true}'


@pytest.mark.parametrize("name", sorted({**COMMANDS, **FILE_COMMANDS, **ROOT_COMMANDS}))
def test_an_out_under_a_file_is_refused_before_any_work(name, tmp_path, capsys):
    from cosim.cli import main

    argv = {**COMMANDS, **FILE_COMMANDS, **ROOT_COMMANDS}[name]
    blocker = tmp_path / "afile"
    blocker.write_text("keep me")
    assert main([*argv, "--out", str(blocker / "out")]) == 2
    err = capsys.readouterr().err
    assert "afile is a file, not a folder" in err and "Traceback" not in err, err
    assert blocker.read_text() == "keep me"
    if name in COMMANDS or name in ROOT_COMMANDS:
        assert main([*argv, "--out", str(blocker)]) == 2  # the output folder itself a file
        assert "is a file, not a folder" in capsys.readouterr().err
