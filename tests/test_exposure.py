"""Nothing listens beyond loopback unless asked: each refusal, each opt-in, at the entry points."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bridge.exposure import ALLOW_ENV, ExposureError, exposure_problems, is_loopback
from bridge.transport import zenoh_config
from bridge.zenoh_config_file import ZenohConfigError, load_zenoh_overlay

ROOT = Path(__file__).resolve().parents[1]
REMOTE = "tcp/192.0.2.7:7447"  # TEST-NET-1: never a real host


@pytest.mark.parametrize(
    "endpoint, local",
    [
        ("tcp/127.0.0.1:7447", True),
        ("tcp/127.8.0.1:0", True),
        ("tcp/[::1]:7447", True),
        ("tls/localhost:7447", True),
        ("tcp/127.0.0.1:7447#iface=lo", True),
        ("unixsock-stream//tmp/zenoh.sock", True),
        ("tcp/[::]:7447", False),
        ("tcp/0.0.0.0:7447", False),
        ("udp/10.0.0.3:7447", False),
        ("tcp/robot.lan:7447", False),  # a name: whatever it resolves to is not ours to vouch for
    ],
)
def test_loopback_is_told_from_every_other_address(endpoint, local):
    assert is_loopback(endpoint) is local


def test_zenohs_default_listeners_are_never_used():
    """A router or peer given no listen endpoint listens nowhere (Zenoh's default: every interface)."""
    for mode in ("router", "peer", "client"):
        conf = zenoh_config(mode=mode)
        assert json.loads(conf.get_json("listen/endpoints")) == []
        assert exposure_problems(conf) == []


@pytest.mark.parametrize(
    "kwargs, allowance, named",
    [
        (
            {"mode": "router", "listen": ["tcp/0.0.0.0:7447"]},
            "plain-remote-listen",
            "listening on tcp/0.0.0.0:7447",
        ),
        ({"mode": "router", "listen": ["tcp/[::]:0"]}, "plain-remote-listen", "listening on tcp/[::]:0"),
        ({"mode": "client", "connect": [REMOTE]}, "plain-remote-connect", f"connecting to {REMOTE}"),
        ({"mode": "client", "multicast_scouting": True}, "multicast-scouting", "multicast scouting on"),
    ],
)
def test_each_exposure_is_refused_unless_allowed(monkeypatch, kwargs, allowance, named):
    monkeypatch.delenv(ALLOW_ENV, raising=False)
    with pytest.raises(ExposureError, match=named.replace("[", r"\[").replace("]", r"\]")) as err:
        zenoh_config(**kwargs)
    assert allowance in str(err.value) and "docs/security.md" in str(err.value)
    monkeypatch.setenv(ALLOW_ENV, f"{allowance}")
    assert exposure_problems(zenoh_config(**kwargs)) != []  # still exposed: allowed, not hidden
    zenoh_config(**kwargs)  # no refusal


def test_tls_and_loopback_need_no_allowance(monkeypatch):
    monkeypatch.delenv(ALLOW_ENV, raising=False)
    zenoh_config(mode="router", listen=["tls/[::]:7447"], connect=["tls/192.0.2.7:7447"])
    zenoh_config(mode="router", listen=["tcp/127.0.0.1:0"], connect=["tcp/[::1]:7447"])
    zenoh_config(mode="client", connect=["quic/192.0.2.7:7447"])


def test_a_config_file_allows_what_it_asks_for_and_nothing_else(tmp_path, monkeypatch):
    monkeypatch.delenv(ALLOW_ENV, raising=False)
    asks = tmp_path / "lan_router.json5"
    asks.write_text("{ listen: { endpoints: ['tcp/0.0.0.0:7447'] } }")
    with pytest.raises(ExposureError, match="lan_router.json5.*listening on tcp/0.0.0.0:7447"):
        load_zenoh_overlay(asks)  # the file alone exposes it: refused when it is read
    means_it = tmp_path / "lan_router_allowed.json5"
    means_it.write_text(
        "{ cosim_allow: ['plain-remote-listen'], listen: { endpoints: ['tcp/0.0.0.0:7447'] } }"
    )
    overlay = load_zenoh_overlay(means_it)
    assert overlay.allow == {"plain-remote-listen"} and "cosim_allow" not in overlay.values
    conf = zenoh_config(mode="router", overlay=overlay)
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/0.0.0.0:7447"]
    with pytest.raises(ExposureError, match=f"connecting to {REMOTE}"):
        zenoh_config(mode="router", connect=[REMOTE], overlay=overlay)  # only what it allowed
    typo = tmp_path / "typo.json5"
    typo.write_text("{ cosim_allow: ['plain-remote-listener'] }")
    with pytest.raises(ZenohConfigError, match="typo.json5.*unknown allowance 'plain-remote-listener'"):
        load_zenoh_overlay(typo)
    monkeypatch.setenv(ALLOW_ENV, "multicast")
    with pytest.raises(ZenohConfigError, match=f"{ALLOW_ENV}.*unknown allowance 'multicast'"):
        zenoh_config()


def test_the_robot_profiles_pass_as_they_are(monkeypatch, tmp_path):
    """The secured robot link (docs/security.md) is TLS beyond loopback: nothing to allow. (Their
    certificate paths and access rules are left out: make_certs.sh writes the files they name.)"""
    from bridge.zenoh_config_file import parse_json5

    monkeypatch.delenv(ALLOW_ENV, raising=False)
    zen = ROOT / "robots" / "scout_mini" / "zenoh"
    for name in ("robot_router.json5", "workstation_router.json5"):
        values = parse_json5((zen / name).read_text(), name)
        values.pop("transport", None), values.pop("access_control", None)
        assert values.get("listen") or values.get("connect"), name
        copy = tmp_path / name
        copy.write_text(json.dumps(values))
        zenoh_config(mode="router", overlay=load_zenoh_overlay(copy))


def _run(argv: list[str], env_extra: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    import os

    env = {k: v for k, v in os.environ.items() if k != ALLOW_ENV}
    env.update({"PYTHONPATH": str(ROOT), **(env_extra or {})})
    return subprocess.run(
        [sys.executable, *argv], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )


@pytest.mark.process
@pytest.mark.parametrize(
    "argv",
    [
        ["-m", "bridge.process", "--node", "bridge.demo_nodes:DemoNoop", "--connect", REMOTE],
        ["-m", "runtime.recorder", "--connect", REMOTE, "--out", "unused.mcap"],
        ["-m", "cosim.cli", "robot", "dock", "--connect", REMOTE],
        ["-m", "cosim.cli", "robot", "record", "--connect", REMOTE, "--out", "unused"],
    ],
    ids=["node process", "recorder", "robot dock", "robot record"],
)
def test_a_plain_remote_connect_is_refused_at_start_up(argv):
    """Exit 2 naming the endpoint, no traceback, before any session opens (nothing answers there)."""
    got = _run(argv)
    text = got.stdout + got.stderr
    assert got.returncode == 2, text[-2000:]
    assert f"connecting to {REMOTE} without TLS" in text and "Traceback" not in text, text[-2000:]
