"""Shared fixtures, and the test tiers.

Tiers (markers registered in ``pyproject.toml``; the README says which to run when):

- unit: every test not marked ``process``, ``integration`` or ``slow`` (``make unit``); in-process
  tests of a second or less, the tier to run every minute.
- ``integration``: in-process but seconds each (model fits and exports, closed-loop episodes,
  property sweeps, rendering; ``make test-integration``).
- ``process``: tests that start OS processes (node graphs, ``cosim`` subprocesses, fresh
  interpreters), open real Zenoh sessions or start Ray (``make test-process``).
- ``slow``: long closed-loop runs, excluded by default (``make test-slow``).

A test is ``process`` when it or its module (``pytestmark``) carries the mark, or when it uses
the ``zenoh_router`` fixture below (marked at collection, see ``pytest_collection_modifyitems``).

The unit tier keeps itself honest: a test without the ``process`` mark that starts a process or
opens a Zenoh session fails at teardown, naming what it started (``_unit_tier_stays_in_process``).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
# On pytest-xdist workers (make pytest runs two on two cores) torch and OpenMP get one thread each,
# before any test module imports torch: two workers with a thread per core each would spin
# against each other in OpenMP barriers (a torch test ran 27x slower beside two busy neighbours).
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ.setdefault("OMP_NUM_THREADS", "1")

import _posixsubprocess  # noqa: E402
import subprocess  # noqa: E402
from typing import NamedTuple  # noqa: E402

import pytest  # noqa: E402
import zenoh  # noqa: E402

# Tests using any of these fixtures are marked ``process`` at collection.
PROCESS_FIXTURES = frozenset({"zenoh_router"})
# Short helper commands the product runs in-process code paths (``git rev-parse`` for the code
# commit of a run, ``git show`` for a policy revision): allowed in the unit tier.
HELPER_PROGRAMS = frozenset({"git"})


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        if PROCESS_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.process)


@pytest.fixture(autouse=True)
def _unit_tier_stays_in_process(request, monkeypatch):
    """Fail a test outside the ``process`` tier that starts a process or opens a Zenoh session.

    Watched while the test's function-scoped fixtures and body run: ``subprocess`` (every
    ``Popen`` but of ``HELPER_PROGRAMS``), ``multiprocessing`` (fork and spawn) and
    ``zenoh.open``. The test runs as usual and fails at teardown, naming what it started, so it
    can be marked ``process``.
    """
    if request.node.get_closest_marker("process"):
        yield
        return
    started: list[str] = []
    pid = os.getpid()

    def watch(what, real):
        def wrapper(*args, **kwargs):
            if os.getpid() == pid and (name := what(*args)):
                started.append(name)
            return real(*args, **kwargs)

        return wrapper

    def program(args) -> str | None:
        argv = [args] if isinstance(args, (str, bytes, os.PathLike)) else list(args)
        if os.path.basename(os.fsdecode(argv[0])) in HELPER_PROGRAMS:
            return None
        return "process " + " ".join(os.fsdecode(a) for a in argv[:3])

    monkeypatch.setattr(
        subprocess.Popen,
        "_execute_child",
        watch(lambda self, args, *_: program(args), subprocess.Popen._execute_child),
    )
    spawn = watch(lambda *_: "multiprocessing spawn", _posixsubprocess.fork_exec)
    monkeypatch.setattr(_posixsubprocess, "fork_exec", spawn)
    monkeypatch.setattr(os, "fork", watch(lambda *_: "os.fork", os.fork))
    monkeypatch.setattr(zenoh, "open", watch(lambda *_: "zenoh session", zenoh.open))
    yield
    if started:
        pytest.fail(
            f"not marked 'process' but started: {', '.join(dict.fromkeys(started))}; "
            "mark it @pytest.mark.process (tests/conftest.py)",
            pytrace=False,
        )


class ZenohRouter(NamedTuple):
    endpoint: str
    session: object  # zenoh.Session


@pytest.fixture
def zenoh_router():
    """A Zenoh router on a free loopback TCP port: ``(endpoint, session)``."""
    import zenoh

    from bridge.transport import zenoh_config
    from runtime.launcher import free_tcp_port

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    session = zenoh.open(zenoh_config(mode="router", listen=[endpoint]))
    yield ZenohRouter(endpoint, session)
    session.close()
