"""The CI robustness suite can fail: a harsher version of each ``scenarios/ci`` scenario fails it.

A suite that always passes proves nothing. For every scenario in ``scenarios/ci`` this file
takes the shipped file, turns its fault up in code (``dataclasses.replace`` on the parsed
:class:`~cosim.scenario.Scenario`) and checks that the scenario's own, unchanged pass
criteria now reject the run, and for the reason the fault causes (not some unrelated one).
That the shipped versions pass is what ``cosim suite scenarios/ci`` checks in ``make test``.

Runs are in-process (``cosim.run.graph`` via ``run_scenario(in_process=True)``) where the fault
acts in the world or the sensor nodes, and real processes over Zenoh where it needs them
(``link`` faults live in the transport, ``node`` kills in the launcher). The harsher
scenario is written to a YAML file first and loaded from there, because the world and
sensor processes of a multi-process run re-read the scenario from its file.

Every run is a closed-loop episode of 5-50 s of sim time, so all but the cheapest are
``slow``; the unmarked ones end within a few seconds of sim time and stay in the default
selection.

Three scenarios have no harsher version here, because none within the fault ranges fails
reliably (a harsher run that fails for one noise realisation and docks for the next would be a
test that passes by luck):

- wide_start: no reachable start wider than the shipped one in its scene.
- depth_noise and ir_interference (marker policy): where depth is bad the marker falls back to
  its colour-only tag pose. Measured (multi-process, seeds 0/1/2): depth noise x8 + 10 %
  dropouts docks 2 of 3; x50 + 5 % docks 2 of 3; IR tint 1.0 + 60 % dropouts + lights x8 docks
  1 of 3; tint 1.0 + 60 % dropouts + noise x50 docks at seed 0. Whether such a run fails depends
  on the noise realisation (a change in any noise stream, e.g. the LiDAR's, flips it), so none of
  them is a test.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import yaml

from cosim.run.command import run_scenario
from cosim.run.report import RunReport, evaluate_pass
from cosim.scenario import Fault, OdometryFault, Scenario, load_scenario

CI_DIR = Path(__file__).resolve().parents[1] / "scenarios" / "ci"


def ci_scenario(name: str) -> Scenario:
    """A shipped CI scenario, as ``cosim suite`` loads it."""
    path = CI_DIR / f"{name}.yaml"
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such CI scenario")
    return load_scenario(path)


def harsher(sc: Scenario, kind: str, **changes) -> Scenario:
    """``sc`` with the parameters of its first ``kind`` fault replaced by ``changes``."""
    faults = list(sc.faults)
    for i, f in enumerate(faults):
        if f.kind == kind:
            faults[i] = dataclasses.replace(f, params=dataclasses.replace(f.params, **changes))
            return dataclasses.replace(sc, name=f"{sc.name}_harsh", faults=tuple(faults))
    raise ValueError(f"{sc.source}: scenario {sc.name!r} has no {kind!r} fault to make harsher")


def materialize(sc: Scenario, folder: Path) -> Scenario:
    """Write ``sc`` as a scenario file and load it back (processes re-read it from the file)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{sc.name}.yaml"
    path.write_text(yaml.safe_dump(sc.to_dict(), sort_keys=False))
    return load_scenario(path)


def run(sc: Scenario, tmp_path: Path, processes: bool = False) -> RunReport:
    """One scenario run, scored against the scenario's own criteria; no MCAP (time)."""
    sc = materialize(sc, tmp_path / "scenarios")
    report = run_scenario(sc, policy=None, out_dir=tmp_path / sc.name, in_process=not processes, record=False)
    # The verdict must be the evaluation of the criteria, not something the runner made up.
    assert report.passed == evaluate_pass(sc.pass_, report.episodes)[0]
    return report


def only_episode(report: RunReport):
    assert len(report.episodes) == 1
    return report.episodes[0]


def assert_fault_failure(ep) -> None:
    """The episode failed on its own terms: not because a process died or hung, nor unrun.

    A node failure also fails the criteria, so without this check a harsher variant would
    "pass" on a run that never tested the fault (e.g. a process reported hung on a loaded machine).
    """
    assert ep.failure, "a failed episode names its failure"
    assert not ep.failure.startswith(("node_died:", "node_hung:")) and ep.failure != "not_run", ep.failure


def test_harsher_replaces_only_the_named_fault() -> None:
    sc = ci_scenario("lidar_dropout")
    h = harsher(sc, "lidar", frame_drop=0.95)
    assert [f.kind for f in h.faults] == [f.kind for f in sc.faults]
    lidar = h.faults_of("lidar")[0].params
    assert lidar.frame_drop == 0.95 and lidar.dropout == sc.faults_of("lidar")[0].params.dropout
    assert h.faults_of("obstacle") == sc.faults_of("obstacle") and h.pass_ == sc.pass_
    with pytest.raises(ValueError, match="no 'imu' fault"):
        harsher(sc, "imu", noise_scale=2.0)


def test_materialize_round_trips(tmp_path: Path) -> None:
    sc = harsher(ci_scenario("obstacle_on_path"), "obstacle", x_m=None, y_m=None, path_fraction=0.4)
    back = materialize(sc, tmp_path)
    assert len(back.faults) == len(sc.faults)
    assert back.faults == tuple(
        dataclasses.replace(f, line=g.line) for f, g in zip(sc.faults, back.faults, strict=True)
    )
    assert back.pass_ == sc.pass_ and back.robot == sc.robot and back.sensors == sc.sensors


# ---- cheap: these fail within a few seconds of sim time and run in CI ---------------------------


@pytest.mark.integration
def test_lidar_silent_fails_lidar_dropout(tmp_path: Path) -> None:
    """95 % of LiDAR frames lost: the controller stops and, after 2 s without a cloud, gives up."""
    rep = run(harsher(ci_scenario("lidar_dropout"), "lidar", frame_drop=0.95), tmp_path)
    ep = only_episode(rep)
    assert not rep.passed and not ep.success
    assert ep.failure == "stale_inputs" and ep.collisions == 0
    assert ep.sim_time_s < 15.0  # it gives up; it does not sit out the timeout


# ---- slow: closed-loop episodes that run into the scenario timeout --------------------------------


@pytest.mark.slow
def test_nominal_passes_in_process(tmp_path: Path) -> None:
    rep = run(ci_scenario("nominal"), tmp_path)
    ep = only_episode(rep)
    assert rep.passed, rep.extra["reasons"]
    assert ep.final_position_error_m < 0.05 and ep.final_heading_error_deg < 5 and ep.collisions == 0


@pytest.mark.slow
def test_pose_drift_ahead_fails(tmp_path: Path) -> None:
    """The shipped error the other way round and six times larger: the robot believes it is 30 cm
    *ahead*, so it stops short of the plates by more than the contact seek creeps (25 cm), gets no
    charging contact, and its retries stop short too (seeds 0-6 measured, in-process: timeout,
    0.33-0.78 m off, no contact). At 10-15 cm the contact seek reaches the plates for some seeds
    (2 of 7 dock at 15 cm), so those are no test."""
    rep = run(harsher(ci_scenario("pose_drift"), "pose_drift", x_m=0.3), tmp_path)
    ep = only_episode(rep)
    assert not rep.passed and not ep.success and ep.collisions == 0
    assert ep.failure == "timeout", ep.failure  # retrying short of the plates until the scenario ends


@pytest.mark.slow
def test_larger_odometry_drift_fails(tmp_path: Path) -> None:
    """5 % scale, 2 % left/right imbalance, 3x the random walk and a 10 deg/s yaw-rate bias on
    the wheel odometry: the expert ends 0.5-1.4 m from the dock, retrying until the scenario ends,
    without touching anything (seeds 0-6 measured, in-process). The scale, imbalance and walk alone
    no longer fail it reliably: the seating, contact seek and stall retries recover 4-5 cm off the
    axis, and 8-15 % scale errors dock for some seeds and not others."""
    sc = harsher(
        ci_scenario("odometry_drift"),
        "odometry",
        wheel_scale_error=0.05,
        wheel_scale_error_left=0.02,
        drift_xy_m_sqrt_s=0.005,
        drift_yaw_deg_sqrt_s=0.3,
        slip_rate_hz=0.3,
        slip_fraction=0.3,
        yaw_rate_bias_dps=10.0,
    )
    rep = run(sc, tmp_path)
    ep = only_episode(rep)
    assert not rep.passed and not ep.success and ep.collisions == 0
    assert ep.failure == "timeout", ep.failure  # retrying off the dock until the scenario ends


@pytest.mark.slow
def test_blocking_obstacle_fails(tmp_path: Path) -> None:
    """A box across the path (40 % of the start-to-dock line): no docking, and no collision either."""
    sc = harsher(ci_scenario("obstacle_on_path"), "obstacle", x_m=None, y_m=None, path_fraction=0.4)
    rep = run(sc, tmp_path)
    ep = only_episode(rep)
    assert not rep.passed and not ep.success
    assert ep.collisions == 0  # DWA stops in front of it rather than hit it
    assert ep.failure == "timeout", ep.failure  # and waits there until the scenario ends


@pytest.mark.process
@pytest.mark.slow
def test_controller_crash_without_restart_fails_safely_and_named(tmp_path: Path) -> None:
    """The shipped case restarts the controller and docks; killed for good, the run must fail, say
    why (node_died:controller), hit nothing, and the base must stop on its watchdog."""
    import dataclasses

    sc = ci_scenario("controller_crash")
    kill = sc.faults_of("node")[0]
    no_restart = dataclasses.replace(kill, params=dataclasses.replace(kill.params, restart=False))
    sc = dataclasses.replace(sc, faults=(no_restart,), pass_=dataclasses.replace(sc.pass_, timeout_s=12.0))
    rep = run(sc, tmp_path, processes=True)
    ep = only_episode(rep)
    assert not rep.passed
    assert not ep.success and ep.failure == "node_died:controller"
    assert ep.collisions == 0
    assert ep.sim_time_s >= kill.at_s
    # With the controller gone the base stops within its 0.5 s watchdog: the robot covers far
    # less ground than the path to the dock (about 1.7 m) over the rest of the episode.
    assert ep.path_length_m < 1.0, ep.path_length_m
    assert ep.final_position_error_m > 0.3 and math.isfinite(ep.final_position_error_m)


@pytest.mark.slow
def test_larger_gyro_bias_fails(tmp_path: Path) -> None:
    """15 deg/s of gyro z bias: the EKF yaw runs away between the expert's 1 s re-plans."""
    rep = run(harsher(ci_scenario("gyro_bias"), "imu", gyro_bias_dps=(0.0, 0.0, 15.0)), tmp_path)
    ep = only_episode(rep)
    assert not rep.passed and not ep.success
    assert_fault_failure(ep)


@pytest.mark.slow
def test_slip_fails_yard(tmp_path: Path) -> None:
    """Wheel slip bursts on the yard's ground (0.5 Hz, 40 % of the motion lost): the robot reaches
    the docked pose but meets the charging plates faster than the 0.1 m/s bump limit."""
    sc = ci_scenario("yard_outdoor")
    slip = Fault(kind="odometry", params=OdometryFault(slip_rate_hz=0.5, slip_fraction=0.4), at_s=0.0)
    rep = run(dataclasses.replace(sc, name="yard_outdoor_harsh", faults=(*sc.faults, slip)), tmp_path)
    ep = only_episode(rep)
    assert not rep.passed and not ep.success
    assert ep.failure == "collision" and ep.collisions > 0


@pytest.mark.process
@pytest.mark.slow
def test_long_cmd_latency_fails(tmp_path: Path) -> None:
    """400 ms + up to 100 ms jitter on cmd_vel: DWA's commands act on a pose that is long gone."""
    sc = harsher(ci_scenario("cmd_latency"), "link", delay_ms=400.0, jitter_ms=100.0)
    rep = run(sc, tmp_path, processes=True)
    ep = only_episode(rep)
    assert not rep.passed and not ep.success
    assert_fault_failure(ep)


@pytest.mark.process
@pytest.mark.slow
def test_heavy_packet_loss_fails(tmp_path: Path) -> None:
    """97 % of cmd_vel lost: the base watchdog (0.5 s) stops the robot most of the time."""
    rep = run(harsher(ci_scenario("packet_loss"), "link", drop=0.97), tmp_path, processes=True)
    ep = only_episode(rep)
    assert not rep.passed and not ep.success
    assert_fault_failure(ep)


# ---- camera faults under the marker (AprilTag) baseline ---------------------------------------


@pytest.mark.process
@pytest.mark.slow
def test_darker_room_fails_low_light(tmp_path: Path) -> None:
    """At 2 % of the scene's light the tag is no longer found: the acquire turn ends without the
    dock in view (``dock_not_found``), or the dock is lost on the way."""
    rep = run(harsher(ci_scenario("low_light"), "lighting", intensity=0.02), tmp_path, processes=True)
    ep = only_episode(rep)
    assert not rep.passed and not ep.success
    assert ep.failure in ("dock_not_found", "lost_dock"), ep.failure


@pytest.mark.process
@pytest.mark.slow
def test_fully_hidden_face_fails_occluded_dock(tmp_path: Path) -> None:
    """The occluder widened to hide the whole dock face (tag included) from the start: the
    acquire turn ends without the dock in view (``dock_not_found``)."""
    rep = run(harsher(ci_scenario("occluded_dock"), "occlusion", covers=1.0), tmp_path, processes=True)
    ep = only_episode(rep)
    assert not rep.passed and not ep.success
    assert ep.failure == "dock_not_found", ep.failure
