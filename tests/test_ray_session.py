"""A private local Ray instance runs its workers at this process's priority, not Ray's niceness 15."""

from __future__ import annotations

import os

import pytest

from cosim.ray_session import WORKER_NICENESS_ENV, _local_worker_niceness, ray_session


@pytest.mark.process
def test_local_workers_run_at_the_drivers_priority_and_the_environment_is_left_as_it_was():
    assert WORKER_NICENESS_ENV not in os.environ
    with ray_session("local", 1, "test") as ray:

        @ray.remote
        def niceness() -> int:
            return os.nice(0)

        # Ray's own default is 15: starved by any neighbour at the default priority.
        assert ray.get(niceness.remote()) == os.nice(0)
        assert WORKER_NICENESS_ENV not in os.environ


def test_a_niceness_the_user_set_is_kept_and_a_cluster_is_not_touched(monkeypatch):
    monkeypatch.setenv(WORKER_NICENESS_ENV, "7")
    with _local_worker_niceness(local=True):
        assert os.environ[WORKER_NICENESS_ENV] == "7"
    assert os.environ[WORKER_NICENESS_ENV] == "7"
    monkeypatch.delenv(WORKER_NICENESS_ENV)
    with _local_worker_niceness(local=False):
        assert WORKER_NICENESS_ENV not in os.environ
    with _local_worker_niceness(local=True):
        assert os.environ[WORKER_NICENESS_ENV] == "0"
    assert WORKER_NICENESS_ENV not in os.environ
