"""Nothing listens beyond loopback unless asked: the check every Zenoh session passes before it opens.

A Zenoh session that listens on a network address without TLS lets anyone on that network put
``scout/cmd_vel``; one that connects to a remote router without TLS sends the robot's topics in
the clear and takes commands from whoever answers; multicast scouting announces the session to
the whole segment and joins whatever answers. :func:`check_exposure` refuses all three on the
configuration as it would open (defaults, built-in settings and a ``--zenoh-config`` file
merged), unless the run allows that one thing explicitly (docs/security.md):

* in the ``--zenoh-config`` file, ``cosim_allow: ["plain-remote-listen", ...]`` (the file that
  asks for the exposure also says it means it; the key is taken out before Zenoh sees the file);
* or the environment variable ``COSIM_ZENOH_ALLOW=plain-remote-connect,...`` (inherited by every
  process of a run, for a ``--connect`` to a router on another host).

Loopback is ``127.0.0.0/8``, ``::1`` and ``localhost``; ``unixsock-stream`` is local; ``tls`` and
``quic`` (TLS inside) are secure on any address.
"""

from __future__ import annotations

import ipaddress
import json
import os
from collections.abc import Iterable
from typing import Any

from bridge.zenoh_config_file import ZenohConfigError

ALLOW_ENV = "COSIM_ZENOH_ALLOW"
ALLOW_KEY = "cosim_allow"
PLAIN_REMOTE_LISTEN = "plain-remote-listen"
PLAIN_REMOTE_CONNECT = "plain-remote-connect"
MULTICAST_SCOUTING = "multicast-scouting"
ALLOWANCES = (PLAIN_REMOTE_LISTEN, PLAIN_REMOTE_CONNECT, MULTICAST_SCOUTING)
SECURE_PROTOCOLS = ("tls", "quic")
LOCAL_PROTOCOLS = ("unixsock-stream", "unixpipe", "vsock")


class ExposureError(ZenohConfigError):
    """A session would be reachable (or reach out) beyond loopback without TLS, unasked."""

    def __init__(self, source: str, reason: str):
        super().__init__(source, "", reason)


def parse_allowances(values: Iterable[Any], where: str) -> frozenset[str]:
    """Allowance names from a file's list or the environment; an unknown one is an error naming it."""
    out = set()
    for v in values:
        name = str(v).strip()
        if not name:
            continue
        if name not in ALLOWANCES:
            raise ExposureError(where, f"unknown allowance {name!r} (one of {', '.join(ALLOWANCES)})")
        out.add(name)
    return frozenset(out)


def allowances_from_env() -> frozenset[str]:
    return parse_allowances(os.environ.get(ALLOW_ENV, "").split(","), ALLOW_ENV)


def _host(endpoint: str) -> tuple[str, str]:
    """(protocol, host) of a locator such as ``tcp/127.0.0.1:7447#iface=lo`` or ``tls/[::1]:7447``."""
    proto, _, rest = endpoint.partition("/")
    rest = rest.split("#", 1)[0].split("?", 1)[0]
    if rest.startswith("["):
        return proto, rest[1:].split("]", 1)[0]
    return proto, rest.rsplit(":", 1)[0] if ":" in rest else rest


def is_loopback(endpoint: str) -> bool:
    """True for a locator only this host can reach."""
    proto, host = _host(endpoint)
    if proto in LOCAL_PROTOCOLS:
        return True
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: resolved by Zenoh, to an address we cannot vouch for


def _for_mode(value: Any, mode: str) -> list[str]:
    """Zenoh's endpoint lists: a list, or per mode ``{"router": [...], "peer": [...]}`` (defaults)."""
    if isinstance(value, dict):
        value = value.get(mode, [])
    return [str(v) for v in value or []]


def _get(conf: Any, key: str) -> Any:
    return json.loads(conf.get_json(key))


#: (config key, allowance, what a plain endpoint beyond loopback there means)
_ENDPOINTS = (
    (
        "listen/endpoints",
        PLAIN_REMOTE_LISTEN,
        "listening on {ep} without TLS: anyone on that network can put scout/cmd_vel "
        "(listen on tcp/127.0.0.1, use tls/..., or allow {allowance})",
    ),
    (
        "connect/endpoints",
        PLAIN_REMOTE_CONNECT,
        "connecting to {ep} without TLS: the link crosses a network in the clear "
        "(use tls/..., docs/security.md, or allow {allowance})",
    ),
)


def exposure_problems(conf: Any, allow: frozenset[str] = frozenset()) -> list[str]:
    """What the configuration would expose without an allowance, each with the allowance that permits it."""
    mode = _get(conf, "mode") or "peer"
    problems = []
    for key, allowance, text in _ENDPOINTS:
        if allowance in allow:
            continue
        for ep in _for_mode(_get(conf, key), mode):
            if _host(ep)[0] not in SECURE_PROTOCOLS and not is_loopback(ep):
                problems.append(text.format(ep=ep, allowance=allowance))
    multicast = _get(conf, "scouting/multicast/enabled")
    if MULTICAST_SCOUTING not in allow and multicast is not False:  # Zenoh's default (null) is on
        problems.append(
            f"multicast scouting on: the session announces itself to the whole network segment "
            f"(scouting/multicast/enabled: false, or allow {MULTICAST_SCOUTING})"
        )
    return problems


def check_exposure(conf: Any, allow: frozenset[str], where: str) -> None:
    """Raise :class:`ExposureError` naming ``where`` and every exposure ``allow`` does not permit."""
    problems = exposure_problems(conf, allow)
    if problems:
        more = f"; allowances: {ALLOW_KEY} in the --zenoh-config file or {ALLOW_ENV} (docs/security.md)"
        raise ExposureError(where, "; ".join(problems) + more)
