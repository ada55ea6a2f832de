"""The secured robot link: mutual TLS and deny-by-default access control (docs/security.md).

Everything runs on loopback with certificates made in the test by the shipped
``robots/scout_mini/zenoh/make_certs.sh`` and the shipped profile files (the robot router's
listener moved to ``tls/127.0.0.1:0``). The router here stands in for the robot's
zenoh-bridge-ros2dds; the clients carry the identities of the processes (CN = node name).

How "nothing arrives" is shown without sleeping: a router handles what comes in on one link in
order, and sends what goes out on one link in order. So if A puts a forged sample and then a
legitimate one, and the legitimate one has made it through (seen by some subscriber), the
router has already dropped or forwarded the forged one; a sample the router forwards to B after
that is queued behind anything forwarded to B before. When B then receives a sample sent after
that point, everything forwarded to B earlier has arrived. Each negative test also runs against
the same TLS router without access control, where the forged sample must arrive: the procedure
can see a leak.
"""

from __future__ import annotations

import shutil
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from bridge.process import SHUTDOWN_KEY, control_key
from bridge.transport import listening_endpoints, local_endpoint, zenoh_config
from bridge.zenoh_config_file import ZenohOverlay, load_zenoh_overlay

pytestmark = pytest.mark.process

PROFILE = Path(__file__).resolve().parents[1] / "robots" / "scout_mini" / "zenoh"
WAIT_S = 15.0  # deadline for anything that must arrive; nothing waits this long when it works
CMD_VEL = "scout/cmd_vel"
SHUTDOWN = control_key(SHUTDOWN_KEY, "")


@pytest.fixture(scope="module")
def profile(tmp_path_factory) -> Path:
    """The shipped profile files beside freshly made certificates; plus an impostor CA's."""
    # make_certs.sh needs openssl; without it these tests fail here rather than skip unseen
    assert shutil.which("openssl"), "openssl not found: the shipped make_certs.sh needs it"
    root = tmp_path_factory.mktemp("profile")
    for f in PROFILE.glob("*.json5"):
        shutil.copy(f, root / f.name)
    subprocess.run(
        ["bash", str(PROFILE / "make_certs.sh"), str(root / "certs")], check=True, capture_output=True
    )
    # Same common name as the controller, signed by a CA the robot does not trust.
    subprocess.run(
        ["bash", str(PROFILE / "make_certs.sh"), str(root / "rogue")],
        check=True,
        capture_output=True,
        env={"PATH": "/usr/bin:/bin", "CLIENTS": "controller"},
    )
    return root


def _router_overlay(profile: Path, acl: bool) -> ZenohOverlay:
    overlay = load_zenoh_overlay(profile / "robot_router.json5")
    overlay.values["listen"] = {"endpoints": ["tls/127.0.0.1:0"]}  # loopback only, any free port
    if not acl:
        overlay.values.pop("access_control")
    return overlay


@pytest.fixture
def robot_router(profile: Path, request) -> Iterator[str]:
    """The robot's router (access control on unless the test is parametrized with acl=False)."""
    acl = getattr(request, "param", True)
    session = zenoh.open(
        zenoh_config(
            mode="router", listen=["tls/127.0.0.1:0"], overlay=_router_overlay(profile, acl), adminspace=True
        )
    )
    try:
        endpoint = local_endpoint(listening_endpoints(session))
        assert endpoint and endpoint.startswith("tls/127.0.0.1:")
        yield endpoint
    finally:
        session.close()


class Sessions:
    def __init__(self, profile: Path, endpoint: str):
        self.profile = profile
        self.endpoint = endpoint
        self.open: list = []

    def client(self, identity: str, config: Path | None = None):
        overlay = load_zenoh_overlay(config or self.profile / f"{identity}.json5")
        session = zenoh.open(zenoh_config(mode="client", connect=[self.endpoint], overlay=overlay))
        self.open.append(session)
        return session

    def close(self) -> None:
        for s in reversed(self.open):
            s.close()


@pytest.fixture
def sessions(profile: Path, robot_router: str) -> Iterator[Sessions]:
    s = Sessions(profile, robot_router)
    try:
        yield s
    finally:
        s.close()


class Inbox:
    """What one subscriber received, with a bounded wait for a condition on it."""

    def __init__(self, session, key: str):
        self.items: list[str] = []
        self._cond = threading.Condition()
        # On Zenoh's own receive thread (indirect=False): a Python callback normally runs on a
        # thread per subscriber, which would lose the order of samples across two subscribers.
        self.sub = session.declare_subscriber(key, zenoh.handlers.Callback(self._on, indirect=False))

    def _on(self, sample) -> None:
        with self._cond:
            self.items.append(sample.payload.to_string())
            self._cond.notify_all()

    def wait_for(self, item: str, timeout_s: float = WAIT_S) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: item in self.items, timeout_s)

    def clear(self) -> None:
        with self._cond:
            self.items.clear()


def _until_received(put: Callable[[str], None], inbox: Inbox, tag: str) -> None:
    """Put ``tag-N`` until the inbox has one: routes are in place once a sample went through."""
    deadline = time.monotonic() + WAIT_S
    n = 0
    while time.monotonic() < deadline:
        item = f"{tag}-{n}"
        put(item)
        if inbox.wait_for(item, 0.2):
            return
        n += 1
    raise AssertionError(f"no {tag} sample arrived within {WAIT_S:.0f} s: the allowed path does not work")


def _tls_only(profile: Path, tmp_path: Path, **tls: str) -> Path:
    """A client configuration with the given TLS settings and nothing else."""
    body = ", ".join(f'{k}: "{v}"' for k, v in tls.items())
    path = tmp_path / "client.json5"
    path.write_text(f"{{transport: {{link: {{tls: {{ {body}, enable_mtls: true }} }} }} }}")
    return path


def test_a_client_without_a_certificate_or_with_a_foreign_one_is_refused(profile, robot_router, tmp_path):
    sessions = Sessions(profile, robot_router)
    try:
        no_cert = _tls_only(profile, tmp_path, root_ca_certificate=str(profile / "certs" / "ca.pem"))
        with pytest.raises(zenoh.ZError):
            sessions.client("anonymous", no_cert)
        rogue = profile / "rogue"
        foreign = _tls_only(
            profile,
            tmp_path,
            root_ca_certificate=str(profile / "certs" / "ca.pem"),
            connect_certificate=str(rogue / "controller.pem"),
            connect_private_key=str(rogue / "controller.key"),
        )
        with pytest.raises(zenoh.ZError):
            sessions.client("rogue controller", foreign)
        plain_tcp = robot_router.replace("tls/", "tcp/")
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh_config(mode="client", connect=[plain_tcp]))
        # ... while the same router admits the real controller.
        assert sessions.client("controller").info.routers_zid()
    finally:
        sessions.close()


@pytest.mark.parametrize("robot_router", [True, False], ids=["acl", "no-acl-control"], indirect=True)
def test_only_the_controller_puts_cmd_vel(sessions, request):
    acl = request.node.callspec.params["robot_router"]
    base, controller, policy = (sessions.client(n) for n in ("base", "controller", "policy"))
    to_base = Inbox(base, CMD_VEL)
    to_controller = Inbox(controller, "scout/dock/plan")
    _until_received(lambda s: policy.put("scout/dock/plan", s), to_controller, "plan")
    _until_received(lambda s: controller.put(CMD_VEL, s), to_base, "warm-up")
    to_base.clear()

    policy.put(CMD_VEL, "forged")
    policy.put("scout/dock/plan", "after-forged")  # same link: handled after the forged put
    assert to_controller.wait_for("after-forged")
    controller.put(CMD_VEL, "genuine")  # queued to the base behind anything forwarded before
    assert to_base.wait_for("genuine")
    if acl:
        assert to_base.items == ["genuine"], "a process without permission put cmd_vel"
    else:
        assert to_base.items == ["forged", "genuine"]


@pytest.mark.parametrize("robot_router", [True, False], ids=["acl", "no-acl-control"], indirect=True)
def test_only_the_base_subscribes_to_cmd_vel(sessions, request):
    acl = request.node.callspec.params["robot_router"]
    base, controller, policy = (sessions.client(n) for n in ("base", "controller", "policy"))
    eavesdrop = Inbox(policy, CMD_VEL)  # declared before the status subscription, on one link
    status = Inbox(policy, "scout/dock/status")
    _until_received(lambda s: controller.put("scout/dock/status", s), status, "status")
    # The controller's writer must know cmd_vel has a subscriber at all (Zenoh filters at the
    # writer): the base's subscription, which it may hold.
    _until_received(lambda s: controller.put(CMD_VEL, s), Inbox(base, CMD_VEL), "warm-up")

    controller.put(CMD_VEL, "command")
    controller.put("scout/dock/status", "after-command")
    assert status.wait_for("after-command")
    if acl:
        assert eavesdrop.items == [], "a process without permission received cmd_vel"
    else:
        assert eavesdrop.items[-1:] == ["command"]


@pytest.mark.parametrize("robot_router", [True, False], ids=["acl", "no-acl-control"], indirect=True)
def test_only_the_launcher_can_shut_the_run_down(sessions, request):
    acl = request.node.callspec.params["robot_router"]
    base, controller, policy, launcher = (
        sessions.client(n) for n in ("base", "controller", "policy", "launcher")
    )
    shutdowns = Inbox(base, SHUTDOWN)
    commands = Inbox(base, CMD_VEL)
    plans = Inbox(controller, "scout/dock/plan")
    _until_received(lambda s: policy.put("scout/dock/plan", s), plans, "plan")
    _until_received(lambda s: controller.put(CMD_VEL, s), commands, "warm-up")

    policy.put(SHUTDOWN, "forged")
    policy.put("scout/dock/plan", "after-forged")
    assert plans.wait_for("after-forged")
    controller.put(CMD_VEL, "after-forged")
    assert commands.wait_for("after-forged")
    assert shutdowns.items == ([] if acl else ["forged"])

    launcher.put(SHUTDOWN, "stop")
    assert shutdowns.wait_for("stop")


@pytest.mark.parametrize("robot_router", [True, False], ids=["acl", "no-acl-control"], indirect=True)
def test_workstation_router_watches_everything_but_cmd_vel(sessions, request):
    """Router to router over mutual TLS: the workstation gets the controller's odometry, not cmd_vel."""
    acl = request.node.callspec.params["robot_router"]
    overlay = load_zenoh_overlay(sessions.profile / "workstation_router.json5")
    overlay.values["connect"] = {"endpoints": [sessions.endpoint]}
    overlay.values["listen"] = {"endpoints": ["tcp/127.0.0.1:0"]}
    workstation = zenoh.open(zenoh_config(mode="router", overlay=overlay))
    sessions.open.append(workstation)
    base, controller = sessions.client("base"), sessions.client("controller")
    commands = Inbox(workstation, CMD_VEL)  # declared first: the robot router sees it first
    filtered = Inbox(workstation, "scout/odometry/filtered")
    _until_received(lambda s: controller.put("scout/odometry/filtered", s), filtered, "filtered")
    _until_received(lambda s: controller.put(CMD_VEL, s), Inbox(base, CMD_VEL), "warm-up")

    controller.put(CMD_VEL, "command")
    controller.put("scout/odometry/filtered", "after-command")
    assert filtered.wait_for("after-command")
    if acl:
        assert commands.items == [], "cmd_vel left the robot"
    else:
        assert commands.items[-1:] == ["command"]


def test_launcher_supervises_robot_processes_through_the_secured_router(profile, robot_router, tmp_path):
    """The real launcher and node processes, each with its certificate: alive, then stopped by
    the launcher's shutdown message alone (every process exits 0 on its own)."""
    from runtime.launcher import Launcher, load_launch

    specs = [s for s in load_launch("robots/scout_mini/launch_robot.yaml") if s.name != "base"]  # no CAN here
    launcher = Launcher(
        specs,
        mode="realtime",
        router=robot_router,
        zenoh_config=profile / "launcher.json5",
        node_zenoh_config=profile,
        log_dir=tmp_path / "logs",
        echo_logs=False,
    )
    with launcher:
        launcher.wait_alive(timeout_s=60)
        launcher.session.put(SHUTDOWN, b"")
        codes = {name: proc.popen.wait(timeout=WAIT_S) for name, proc in launcher.procs.items()}
    assert codes == {"controller": 0, "policy": 0}
    assert launcher.failures == []
    for name in codes:
        assert "stopped (shutdown message)" in (tmp_path / "logs" / f"{name}.log").read_text()
