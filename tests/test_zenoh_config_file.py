"""``--zenoh-config FILE``: JSON5 merged over the built-in configuration, bad files refused
with the file and key named (exit 2 from every process)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from bridge.transport import zenoh_config
from bridge.zenoh_config_file import ZenohConfigError, load_zenoh_overlay, parse_json5


def _write(tmp_path: Path, text: str, name: str = "z.json5") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _config_dict(**kwargs) -> dict:
    return json.loads(str(zenoh_config(**kwargs)))


def test_json5_forms_that_zenoh_files_use():
    text = """// comment
    {
      unquoted: 'single', "quoted": "a\\"b", /* block */
      hex: 0x1F, neg: -2, frac: .5, exp: 1e3, inf: -Infinity,
      list: [1, 2, ],   // trailing commas
      nested: {deep: {x: true, y: null}},
    }"""
    got = parse_json5(text)
    assert got["unquoted"] == "single" and got["quoted"] == 'a"b'
    assert (got["hex"], got["neg"], got["frac"], got["exp"]) == (31, -2, 0.5, 1000.0)
    assert got["inf"] == -math.inf and got["list"] == [1, 2]
    assert got["nested"] == {"deep": {"x": True, "y": None}}


def test_syntax_error_names_file_line_and_column(tmp_path):
    path = _write(tmp_path, "{\n  mode: 'router',\n  listen: {endpoints: [\"tcp/127.0.0.1:0\"] \n  oops\n}")
    with pytest.raises(ZenohConfigError) as err:
        load_zenoh_overlay(path)
    assert str(err.value).startswith(f"{path}:4:3: JSON5 syntax")


@pytest.mark.parametrize(
    ("text", "key", "reason"),
    [
        ("{transport: {link: {tls: {enable_mtls: 'yes'}}}}", "transport/link/tls/enable_mtls", "boolean"),
        ("{transport: {link: {tls: {bogus: 1}}}}", "transport/link/tls/bogus", "unknown key"),
        ("{mode: 'robot'}", "mode", "router"),
        (
            "{transport: {link: {tls: {root_ca_certificate: 'certs/none.pem'}}}}",
            "root_ca_certificate",
            "no such",
        ),
        (
            "{access_control: {enabled: true, default_permission: 'deny',"
            " rules: [{id: 'r', permission: 'allow', messages: ['put'], key_exprs: ['a']}],"
            " subjects: [{id: 's'}], policies: [{subjects: ['s'], rules: ['r', 'missing']}]}}",
            "access_control/policies[0]/rules[1]",
            "no rule with id 'missing'",
        ),
        (
            "{access_control: {enabled: true, rules: [], subjects: [{id: 's'}, {id: 's'}], policies: []}}",
            "access_control/subjects[1]/id",
            "repeated",
        ),
    ],
)
def test_bad_values_name_the_file_and_the_key(tmp_path, text, key, reason):
    path = _write(tmp_path, text)
    with pytest.raises(ZenohConfigError) as err:
        load_zenoh_overlay(path)
    message = str(err.value)
    assert message.startswith(str(path)) and key in message and reason in message


def test_file_merges_over_the_built_in_configuration(tmp_path):
    (tmp_path / "certs").mkdir()
    (tmp_path / "certs" / "ca.pem").write_text("placeholder")
    path = _write(
        tmp_path,
        "{transport: {link: {tls: {root_ca_certificate: 'certs/ca.pem', enable_mtls: true}}},"
        " connect: {endpoints: ['tls/127.0.0.1:7447']}}",
    )
    overlay = load_zenoh_overlay(path)
    got = _config_dict(mode="client", connect=["tcp/127.0.0.1:1"], overlay=overlay)
    tls = got["transport"]["link"]["tls"]
    # Set by the file; the relative path is taken from the file's folder.
    assert tls["enable_mtls"] is True and tls["root_ca_certificate"] == str(tmp_path / "certs" / "ca.pem")
    assert got["connect"]["endpoints"] == ["tls/127.0.0.1:7447"]  # a list replaces the built-in one
    # Kept from the built-in configuration: what the file does not mention.
    assert got["mode"] == "client" and got["scouting"]["multicast"]["enabled"] is False
    assert got["transport"]["shared_memory"]["enabled"] is True


@pytest.mark.process
def test_a_process_exits_2_naming_file_and_key(tmp_path):
    bad = _write(tmp_path, "{transport: {link: {tls: {enable_mtls: 3}}}}")
    for argv in (
        ["-m", "bridge.process", "--node", "bridge.demo_nodes:DemoSource"],
        ["-m", "runtime.recorder", "--out", str(tmp_path / "mcap")],
    ):
        proc = subprocess.run(
            [sys.executable, *argv, "--connect", "tcp/127.0.0.1:9", "--zenoh-config", str(bad)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 2, proc.stderr
        assert str(bad) in proc.stderr and "transport/link/tls/enable_mtls" in proc.stderr


def test_cosim_run_refuses_a_bad_file_before_starting_anything(tmp_path, capsys):
    from cosim.cli import main

    bad = _write(tmp_path, "{scouting: {multicast: {enabled: 'no'}}}")
    out = tmp_path / "run"
    rc = main(["run", "scenarios/ci/nominal.yaml", "--zenoh-config", str(bad), "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "scouting/multicast/enabled" in err
    assert not (out / "episodes.jsonl").exists()
    rc = main(
        ["run", "scenarios/ci/nominal.yaml", "--node-zenoh-config", str(tmp_path / "none"), "--out", str(out)]
    )
    assert rc == 2 and "none" in capsys.readouterr().err


@pytest.mark.process
def test_launcher_checks_every_node_file_up_front(tmp_path):
    from runtime.launcher import Launcher, LaunchError, NodeSpec

    specs = [NodeSpec(name="controller", node="policies.nodes:ControllerNode")]
    folder = tmp_path / "identities"
    folder.mkdir()
    with pytest.raises(LaunchError, match="controller.*controller.json5"):
        Launcher(specs, node_zenoh_config=folder)
    _write(folder, "{transport: {link: {tls: {connect_certificate: 'missing.pem'}}}}", "controller.json5")
    with pytest.raises(ZenohConfigError, match="connect_certificate: no such file"):
        Launcher(specs, node_zenoh_config=folder)


def test_cosim_replay_refuses_a_bad_file(tmp_path, capsys):
    from cosim.cli import main

    bad = _write(tmp_path, "{connect: {endpoints: 'tcp/127.0.0.1:7447'}}")  # a string, not a list
    recording = tmp_path / "episode_000.mcap"
    recording.write_bytes(b"")
    assert main(["replay", str(recording), "--zenoh-config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "connect/endpoints" in err
