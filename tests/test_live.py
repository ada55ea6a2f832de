"""Live view: a Foxglove WebSocket client sees the recorder's topics with ROS 2 schemas and gets
the CDR bytes exactly as they were published (foxglove-sdk server, websockets client, loopback)."""

from __future__ import annotations

import json
import struct
import time

import pytest
import websockets.sync.client as ws_client

from bridge import messages as msgs

SUBPROTOCOL = "foxglove.sdk.v1"  # what foxglove-sdk 0.30 serves (Foxglove app >= 2.x)


def _recv_until(ws, pred, timeout_s: float = 5.0):
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError("live view: expected message not received in time")
        raw = ws.recv(timeout=left)
        got = pred(raw)
        if got is not None:
            return got


def test_foxglove_client_gets_schemas_and_the_exact_cdr_bytes():
    from bridge.live import FoxgloveLive
    from runtime.recorder import EpisodeRecorder

    first = msgs.serialize(msgs.odometry(1.0, 0.5, -0.2, 0.3, 0.1, 0.0), msgs.ODOMETRY)
    second = msgs.serialize(msgs.odometry(1.1, 0.6, -0.2, 0.3, 0.1, 0.0), msgs.ODOMETRY)
    with FoxgloveLive(port=0) as live:
        # through the recorder's path, with no MCAP (live only); unknown keys are not forwarded
        rec = EpisodeRecorder(None, "scout", live=live)
        rec.on_sample("scout/odom", first)
        rec.on_sample("scout/not_a_topic", b"\x00\x01")
        assert live.topics == ["/scout/odom"]
        url = f"ws://127.0.0.1:{live.port}"
        with ws_client.connect(url, subprotocols=[SUBPROTOCOL], open_timeout=5) as ws:

            def advertised(raw):
                if isinstance(raw, str):
                    m = json.loads(raw)
                    if m.get("op") == "advertise":
                        return {c["topic"]: c for c in m["channels"]}
                return None

            channels = _recv_until(ws, advertised)
            ch = channels["/scout/odom"]
            assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg"
            assert ch["schemaName"] == "nav_msgs/msg/Odometry"
            assert "geometry_msgs/PoseWithCovariance pose" in ch["schema"]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": ch["id"]}]}))
            # the subscription takes effect asynchronously: publish until one arrives
            deadline = time.monotonic() + 5.0
            got = None
            while got is None and time.monotonic() < deadline:
                rec.on_sample("scout/odom", second)

                def data(raw):
                    if isinstance(raw, bytes) and raw[0] == 0x01:
                        sub_id, log_time = struct.unpack_from("<IQ", raw, 1)
                        return sub_id, log_time, raw[13:]
                    return None

                try:
                    got = _recv_until(ws, data, timeout_s=0.5)
                except TimeoutError:
                    continue
            assert got is not None, "no message data after subscribing"
            sub_id, log_time, payload = got
            assert sub_id == 7 and payload == second
            assert abs(log_time - time.time_ns()) < 10e9
    assert live.forwarded >= 2


def test_live_view_without_the_extra_names_the_install_command(monkeypatch):
    import builtins

    from bridge import live

    real_import = builtins.__import__

    def no_foxglove(name, *a, **k):
        if name == "foxglove":
            raise ImportError("No module named 'foxglove'")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_foxglove)
    with pytest.raises(RuntimeError, match=r"pip install -e '\.\[live\]'"):
        live.FoxgloveLive(port=0)


def test_a_live_port_that_is_taken_is_refused_before_the_run(tmp_path, capsys):
    import socket

    from cosim.cli import main

    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        out = tmp_path / "run"
        assert main(["run", "scenarios/nominal.yaml", "--live", str(port), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"--live {port}: 127.0.0.1:{port} is taken" in err and "Traceback" not in err
    assert not out.exists()  # refused before anything was made
