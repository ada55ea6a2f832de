"""``cosim compare``: the same seeds for every policy, a matrix independent of the worker count,
policies that cannot start reported as not run, bad input refused with exit 2."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from cosim import cli
from cosim.run.compare import CompareInputError, compare, parse_policy_args
from cosim.run.episodes import WALL_CLOCK_KEYS

# Short episodes: a 3 s timeout ends each one early (deterministic all the same); small sensors.
TINY = """\
name: tiny
seed: 5
episodes: 2
world:
  scene: living_room
  randomize: {textures: false, lighting: false, clutter: 0}
robot:
  start: {distance_m: [1.2, 1.6], bearing_deg: [-20, 20], heading_deg: [-20, 20]}
policy: expert
sensors:
  camera: {width: 160, height: 120, rate_hz: 5}
  lidar: {points_per_s: 20000}
pass: {timeout_s: 3}
"""


@pytest.fixture()
def tiny(tmp_path) -> Path:
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    return path


def _strip(result: dict) -> list[dict]:
    return [
        {k: v for k, v in rec.items() if k not in WALL_CLOCK_KEYS}
        for cell in result["cells"]
        for rec in cell.get("episode_records", [])
    ]


@pytest.mark.process
def test_matrix_is_the_same_on_one_or_two_workers_and_dvdp_without_checkpoint_is_not_run(
    tiny, tmp_path, monkeypatch
) -> None:
    import policies.learned

    monkeypatch.setattr(policies.learned, "SHIPPED_CHECKPOINT", tmp_path / "absent.safetensors")
    pols = ["expert", "marker", "dvdp"]
    one = compare([str(tiny)], pols, out=tmp_path / "w1", workers=1)
    two = compare([str(tiny)], pols, out=tmp_path / "w2", workers=2)
    assert _strip(one) == _strip(two) and len(_strip(one)) == 4
    cells = {c["policy"]: c for c in one["cells"]}
    assert cells["dvdp"]["status"] == "not_run" and "ckpt" in cells["dvdp"]["error"]
    assert cells["expert"]["privileged"] and not cells["marker"]["privileged"]
    # The same starts for every policy: episode i runs seed 5 + i from the same pose.
    for pol in ("expert", "marker"):
        recs = cells[pol]["episode_records"]
        assert [r["seed"] for r in recs] == [5, 6]
    starts = [[r["start_pose"] for r in cells[p]["episode_records"]] for p in ("expert", "marker")]
    assert starts[0] == starts[1]
    # The two policies did drive differently (the records are not copies of each other).
    assert [r["path_length_m"] for r in cells["expert"]["episode_records"]] != [
        r["path_length_m"] for r in cells["marker"]["episode_records"]
    ]
    md = (tmp_path / "w1" / "compare.md").read_text()
    assert "expert (privileged reference)" in md and "not run (cannot start)" in md
    assert json.loads((tmp_path / "w1" / "compare.json").read_text())["policies"] == pols
    assert (tmp_path / "w1" / "compare.png").stat().st_size > 1000


def test_policy_args_inline_and_from_a_file(tmp_path) -> None:
    f = tmp_path / "args.yaml"
    f.write_text("marker: {filter_coef: 0.5}\ndvdp: {ckpt: runs/x}\n")
    got = parse_policy_args(["expert={standoff_m: 0.5}", str(f)], ["expert", "marker", "dvdp"])
    assert got == {"expert": {"standoff_m": 0.5}, "marker": {"filter_coef": 0.5}, "dvdp": {"ckpt": "runs/x"}}
    with pytest.raises(CompareInputError, match="neither NAME=MAPPING"):
        parse_policy_args(["nothing-here"], ["expert"])
    with pytest.raises(CompareInputError, match="expected a mapping"):
        parse_policy_args(["marker=[1, 2]"], ["marker"])


def test_arguments_a_policy_refuses_make_its_cells_not_run(tiny, tmp_path) -> None:
    result = compare(
        [str(tiny)],
        ["marker", "dvdp"],
        out=tmp_path / "o",
        policy_args={"marker": {"no_such_field": 1}, "dvdp": {"ckpt": str(tmp_path / "missing")}},
    )
    cells = {c["policy"]: c for c in result["cells"]}
    assert cells["marker"]["status"] == "not_run" and "no_such_field" in cells["marker"]["error"]
    assert cells["dvdp"]["status"] == "not_run" and "missing" in cells["dvdp"]["error"]


@pytest.mark.parametrize(
    "argv, names",
    [
        (["--policies", "expert,robot"], "--policies"),
        (["--policies", "expert", "--workers", "0"], "--workers"),
        (["--policies", "expert", "--policy-args", "marker={oops"], "--policy-args marker"),
        (["--policies", "expert", "--episodes", "0"], "--episodes"),
    ],
)
def test_bad_input_exits_2_naming_the_option(tiny, tmp_path, argv, names) -> None:
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert cli.main(["compare", str(tiny), "--out", str(tmp_path / "o"), *argv]) == 2
    assert names in err.getvalue()


def test_a_broken_scenario_exits_2_with_file_and_line(tmp_path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nepisodes: -3\n")
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert cli.main(["compare", str(bad), "--policies", "expert", "--out", str(tmp_path / "o")]) == 2
    assert f"{bad}:2: episodes" in err.getvalue()
    with contextlib.redirect_stderr(err):
        assert cli.main(["compare", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert "no such scenario file or folder" in err.getvalue()
