"""What a scenario asks is applied in-process as across processes, or the scenario is refused."""

from __future__ import annotations

from pathlib import Path

import pytest
from short_scenarios import short_expert

from cosim.run.compare import policy_start_problem
from cosim.run.graph import InProcessUnsupported, in_process_problem, run_in_process
from cosim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
CRASH = ROOT / "scenarios" / "ci" / "controller_crash.yaml"


def test_a_node_fault_is_refused_in_process_everywhere_it_would_be_dropped(capsys):
    from cosim.cli import main

    sc = load_scenario(CRASH)
    problem = in_process_problem(sc)
    assert problem is not None and "faults[0] (node, kill controller)" in problem
    with pytest.raises(InProcessUnsupported, match="kills a process"):
        run_in_process(sc)
    # compare and sweep run their episodes in-process: the cell is "not run", with the reason
    assert "kills a process" in (policy_start_problem(sc, "expert") or "")
    assert main(["run", str(CRASH), "--in-process", "--no-record"]) == 2
    assert "--in-process: " in capsys.readouterr().err


@pytest.mark.integration
def test_link_faults_are_applied_in_process_as_across_processes(tmp_path):
    """cmd_vel never arrives: the robot cannot dock. The same episode without the fault docks."""
    path = tmp_path / "link_cut.yaml"
    cut_cmd_vel = "{at_s: 0.0, link: {key: cmd_vel, drop: 1.0}}"
    path.write_text(short_expert("link_cut", timeout_s=25, faults=cut_cmd_vel))
    cut = load_scenario(path)
    assert in_process_problem(cut) is None
    (res,) = run_in_process(cut, with_camera=False)
    assert not res["success"] and res["path_length_m"] < 0.02, res
    path.write_text(short_expert("link_cut", timeout_s=25))
    (res,) = run_in_process(load_scenario(path), with_camera=False)
    assert res["success"] and res["path_length_m"] > 0.5, res
