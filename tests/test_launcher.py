"""Supervision with real processes: death and hang detection, restarts, clean shutdown, barrier deadline."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import zenoh

from bridge.demo_nodes import DemoNoop
from bridge.node import NodeRuntime
from bridge.process import HEARTBEAT_PERIOD_S
from bridge.transport import ZenohTransport, zenoh_config
from runtime.clock import LockstepMaster, ZenohBarrier
from runtime.launcher import HANG_TIMEOUT_S, POLL_S, Launcher, LaunchError, NodeFailure, NodeSpec

pytestmark = pytest.mark.process

REPO = Path(__file__).resolve().parents[1]
NOOP = "bridge.demo_nodes:DemoNoop"
WAIT_S = 20.0
SCHED_SLACK_S = 0.15  # two busy cores: allow a little scheduling delay on top of the rules


def noop(name: str, **kw) -> NodeSpec:
    return NodeSpec(name=name, node=NOOP, params={"name": name}, **kw)


class FailureLog:
    """on_failure callback that timestamps each report and lets a test wait for one."""

    def __init__(self) -> None:
        self.items: list[tuple[float, NodeFailure]] = []
        self.cond = threading.Condition()

    def __call__(self, failure: NodeFailure) -> None:
        with self.cond:
            self.items.append((time.monotonic(), failure))
            self.cond.notify_all()

    def wait(self, name: str, count: int = 1, timeout_s: float = WAIT_S) -> tuple[float, NodeFailure]:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while len(self.of(name)) < count:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(
                        f"no failure #{count} reported for {name} within {timeout_s} s: {self.items}"
                    )
                self.cond.wait(left)
            return self.of(name)[count - 1]

    def of(self, name: str) -> list[tuple[float, NodeFailure]]:
        return [(t, f) for t, f in self.items if f.name == name]


def wait_until(what: str, pred, timeout_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def test_killed_node_is_named_within_1s_and_stopped_node_reported_hung_within_1_5s(tmp_path):
    failures = FailureLog()
    with Launcher(
        [noop("victim"), noop("sleeper")],
        on_failure=failures,
        echo_logs=False,
        log_dir=tmp_path,
        handle_signals=False,
    ) as launcher:
        launcher.wait_alive(60)
        pids = launcher.pids()
        os.kill(pids["victim"], signal.SIGKILL)
        t_kill = time.monotonic()
        t, f = failures.wait("victim")
        assert t - t_kill < 1.0
        assert (f.kind, f.code()) == ("signal", "node_died:victim")
        assert "SIGKILL" in f.detail
        # The SIGSTOP comes soon after start-up: the hang rule must apply from the first heartbeat on.
        assert not failures.of("sleeper")
        os.kill(pids["sleeper"], signal.SIGSTOP)
        t_stop = time.monotonic()
        t, f = failures.wait("sleeper")
        assert (f.kind, f.code()) == ("hung", "node_hung:sleeper")
        assert "missed heartbeats" in f.detail
        assert t - t_stop <= HANG_TIMEOUT_S + POLL_S + SCHED_SLACK_S
        assert t - t_stop >= HANG_TIMEOUT_S - HEARTBEAT_PERIOD_S - POLL_S  # a real timeout, not a false alarm
        assert len(failures.items) == 2
    # shutdown resumed and ended the stopped process too
    for pid in pids.values():
        assert not _alive(pid)


def test_restart_on_failure_up_to_max_restarts_and_not_after_clean_exit(tmp_path):
    failures = FailureLog()
    specs = [noop("flaky", restart="on_failure", max_restarts=2), noop("clean", restart="on_failure")]
    with Launcher(
        specs, on_failure=failures, echo_logs=False, log_dir=tmp_path, handle_signals=False
    ) as launcher:
        seen_pids = []
        for i in range(3):
            launcher.wait_alive(60, names=["flaky"])
            pid = launcher.pids()["flaky"]
            assert pid not in seen_pids
            seen_pids.append(pid)
            assert launcher.restarts("flaky") == i
            os.kill(pid, signal.SIGKILL)
            failures.wait("flaky", count=i + 1)
        # Third death: the budget of two restarts is spent, the node stays down and says so.
        wait_until("the third death to be handled", lambda: launcher.procs["flaky"].reported)
        assert launcher.restarts("flaky") == 2
        assert launcher.pids()["flaky"] == seen_pids[-1]
        assert not launcher.procs["flaky"].restart_pending
        with pytest.raises(LaunchError, match="flaky killed by signal SIGKILL"):
            launcher.wait_alive(5, names=["flaky"])
        # A clean exit (SIGTERM -> exit code 0) is no failure: no report, no restart.
        launcher.wait_alive(60, names=["clean"])
        clean = launcher.procs["clean"].popen
        os.kill(clean.pid, signal.SIGTERM)
        assert clean.wait(timeout=WAIT_S) == 0
        wait_until("the clean exit to be handled", lambda: launcher.procs["clean"].reported)
        assert launcher.restarts("clean") == 0 and launcher.pids()["clean"] == clean.pid
        assert not failures.of("clean")
    assert [f.kind for _, f in failures.items] == ["signal"] * 3


LAUNCHER_SCRIPT = textwrap.dedent("""
    import json, sys, time
    from runtime.launcher import Launcher, NodeSpec
    specs = [NodeSpec(name=n, node="bridge.demo_nodes:DemoNoop", params={"name": n}) for n in ("one", "two")]
    with Launcher(specs, echo_logs=False) as launcher:
        launcher.wait_alive(60)
        print(json.dumps(launcher.pids()), flush=True)
        while True:
            time.sleep(0.05)
""")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_signal_to_launcher_leaves_no_child_process(sig):
    proc = subprocess.Popen(
        [sys.executable, "-c", LAUNCHER_SCRIPT],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 60)
        assert ready, "launcher script never reported its children"
        line = proc.stdout.readline()
        assert line, f"launcher script ended early: {proc.stderr.read()}"
        pids = json.loads(line)
        assert set(pids) == {"one", "two"} and all(_alive(p) for p in pids.values())
        os.kill(proc.pid, sig)
        rc = proc.wait(timeout=15)
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    # KeyboardInterrupt ends Python by re-raising SIGINT; SIGTERM becomes SystemExit(143).
    expected_rc = -signal.SIGINT if sig == signal.SIGINT else 128 + signal.SIGTERM
    assert rc == expected_rc, err
    for name, pid in pids.items():
        assert not _alive(pid), f"{name} (pid {pid}) survived the launcher"
    leftovers = _processes_in_groups(set(pids.values()))
    assert not leftovers, f"processes left in the children's groups: {leftovers}"


def test_barrier_names_a_participant_that_stops_answering_instead_of_hanging(tmp_path):
    failures = FailureLog()  # the launcher will also call the stopped process hung; that is fine here
    with Launcher(
        [noop("steady"), noop("stuck")],
        on_failure=failures,
        echo_logs=False,
        log_dir=tmp_path,
        handle_signals=False,
    ) as launcher:
        launcher.wait_alive(60)
        session = zenoh.open(zenoh_config(mode="client", connect=[launcher.endpoint]))
        transport = ZenohTransport(session)
        missed: list[tuple[str, int]] = []
        deadline_s = 0.5
        barrier = ZenohBarrier(
            session,
            "",
            ["steady", "stuck"],
            deadline_s=deadline_s,
            on_missed=lambda name, tick: missed.append((name, tick)),
        )
        try:
            assert barrier.wait_alive(WAIT_S) == []
            master = LockstepMaster(
                NodeRuntime(DemoNoop("master"), transport, lockstep=True), barrier, dt=0.01
            )
            for _ in range(10):
                master.step()
            assert missed == [] and barrier.stats.ticks == 10
            pid = launcher.pids()["stuck"]
            os.kill(pid, signal.SIGSTOP)
            t0 = time.monotonic()
            master.step()  # tick 10: "stuck" never answers
            elapsed = time.monotonic() - t0
            assert missed == [("stuck", 10)]
            assert deadline_s <= elapsed < deadline_s + 0.5
            assert barrier.stats.missed == {"stuck": 1}
            # Out of the barrier: the run goes on at full speed without it.
            t0 = time.monotonic()
            for _ in range(10):
                master.step()
            assert time.monotonic() - t0 < deadline_s
            assert missed == [("stuck", 10)]
            # Resumed, it acknowledges again and is back in the barrier.
            os.kill(pid, signal.SIGCONT)
            deadline = time.monotonic() + WAIT_S
            while "stuck" in barrier.excluded:
                assert time.monotonic() < deadline, "the resumed participant never rejoined"
                master.step()
            for _ in range(10):
                master.step()
            assert barrier.stats.missed == {"stuck": 1} and "stuck" not in barrier.excluded
        finally:
            barrier.close()
            transport.close()


def _alive(pid: int) -> bool:
    """True if ``pid`` exists and is not a zombie (psutil-free)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


def _processes_in_groups(groups: set[int]) -> list[tuple[int, int]]:
    """(pid, pgid) of every live process whose process group is one of ``groups``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError):
            continue
        state, pgid = fields[0], int(fields[2])
        if pgid in groups and state != "Z":
            found.append((int(entry.name), pgid))
    return found
