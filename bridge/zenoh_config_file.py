"""Zenoh configuration files (JSON5) merged over the built-in configuration.

Every process and the launcher take ``--zenoh-config FILE``: the file's values replace the
built-in ones key by key (``bridge.transport.zenoh_config`` builds those), so a file that
sets only ``transport/link/tls`` keeps the mode, scouting, endpoints and shared memory that
the harness chose. Objects merge recursively; any other value (a list, a string) replaces
the built-in value whole.

A file is checked completely when it is loaded, before a session opens or a process starts:
JSON5 syntax (``FILE:LINE:COL``), every key and value against Zenoh's own schema (Zenoh
names unknown keys and wrong types), every certificate or key file it names (relative paths
are taken from the file's folder, so a profile folder can be moved as a whole), and the
cross-references of ``access_control`` (a policy naming a rule or subject that does not
exist). The error names the file and the key path.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# Keys whose value is a path to a file that must exist (Zenoh 1.x names).
FILE_KEYS = (
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/connect_private_key",
    "transport/link/tls/connect_certificate",
    "transport/auth/usrpwd/dictionary_file",
    "transport/auth/pubkey/known_keys_file",
    "transport/auth/pubkey/private_key_file",
    "transport/auth/pubkey/public_key_file",
)
MAX_FILE_BYTES = 1 << 20  # a configuration file, not a data set


class ZenohConfigError(ValueError):
    """A Zenoh configuration file that cannot be used; ``str()`` names the file and key."""

    def __init__(self, path: str | Path, where: str, reason: str):
        self.path = str(path)
        self.where = where
        self.reason = reason
        super().__init__(f"{self.path}: {where}: {reason}" if where else f"{self.path}: {reason}")


@dataclass
class ZenohOverlay:
    """A loaded configuration file: its values (relative file paths already resolved)."""

    path: Path
    values: dict[str, Any] = field(default_factory=dict)
    allow: frozenset[str] = frozenset()
    """What the file allows beyond loopback (its ``cosim_allow`` list, :mod:`bridge.exposure`)."""

    def leaves(self) -> list[tuple[str, Any]]:
        return list(_leaves(self.values, ""))


# --- JSON5 ---


class _Json5Reader:
    """The JSON5 subset Zenoh's own files use: comments, trailing commas, unquoted keys,
    single-quoted strings, hexadecimal numbers, Infinity and NaN."""

    _IDENT = re.compile(r"[A-Za-z_$][A-Za-z0-9_$]*")
    _NUMBER = re.compile(r"[+-]?(?:0[xX][0-9a-fA-F]+|(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|Infinity|NaN)")
    _ESCAPES = {"b": "\b", "f": "\f", "n": "\n", "r": "\r", "t": "\t", "v": "\v", "0": "\0"}

    def __init__(self, text: str, path: str):
        self.text = text
        self.path = path
        self.pos = 0

    def error(self, reason: str, pos: int | None = None) -> ZenohConfigError:
        pos = self.pos if pos is None else pos
        line = self.text.count("\n", 0, pos) + 1
        col = pos - (self.text.rfind("\n", 0, pos) + 1) + 1
        return ZenohConfigError(f"{self.path}:{line}:{col}", "", f"JSON5 syntax: {reason}")

    def skip(self) -> None:
        text = self.text
        while self.pos < len(text):
            c = text[self.pos]
            if c in " \t\r\n\ufeff\u00a0\u2028\u2029":
                self.pos += 1
            elif text.startswith("//", self.pos):
                end = text.find("\n", self.pos)
                self.pos = len(text) if end < 0 else end + 1
            elif text.startswith("/*", self.pos):
                end = text.find("*/", self.pos + 2)
                if end < 0:
                    raise self.error("unterminated /* comment")
                self.pos = end + 2
            else:
                return

    def document(self) -> Any:
        self.skip()
        value = self.value()
        self.skip()
        if self.pos != len(self.text):
            raise self.error("unexpected text after the value")
        return value

    def value(self) -> Any:
        self.skip()
        if self.pos >= len(self.text):
            raise self.error("unexpected end of file")
        c = self.text[self.pos]
        if c == "{":
            return self.object()
        if c == "[":
            return self.array()
        if c in "\"'":
            return self.string()
        for word, val in (("true", True), ("false", False), ("null", None)):
            if self.text.startswith(word, self.pos):
                self.pos += len(word)
                return val
        m = self._NUMBER.match(self.text, self.pos)
        if m:
            self.pos = m.end()
            return self._number(m.group())
        raise self.error(f"unexpected character {c!r}")

    @staticmethod
    def _number(tok: str) -> int | float:
        sign = -1 if tok.startswith("-") else 1
        body = tok.lstrip("+-")
        if body == "Infinity":
            return sign * math.inf
        if body == "NaN":
            return math.nan
        if body[:2] in ("0x", "0X"):
            return sign * int(body, 16)
        if any(ch in body for ch in ".eE"):
            return sign * float(body)
        return sign * int(body)

    def string(self) -> str:
        quote = self.text[self.pos]
        start = self.pos
        self.pos += 1
        out = []
        text = self.text
        while True:
            if self.pos >= len(text):
                raise self.error("unterminated string", start)
            c = text[self.pos]
            if c == quote:
                self.pos += 1
                return "".join(out)
            if c == "\n":
                raise self.error("line break inside a string", self.pos)
            if c == "\\":
                self.pos += 1
                e = text[self.pos : self.pos + 1]
                if e == "\n":  # line continuation
                    self.pos += 1
                elif e == "u":
                    digits = text[self.pos + 1 : self.pos + 5]
                    if not re.fullmatch(r"[0-9a-fA-F]{4}", digits):
                        raise self.error("bad \\u escape")
                    out.append(chr(int(digits, 16)))
                    self.pos += 5
                else:
                    out.append(self._ESCAPES.get(e, e))
                    self.pos += 1
                continue
            out.append(c)
            self.pos += 1

    def object(self) -> dict[str, Any]:
        self.pos += 1
        out: dict[str, Any] = {}
        while True:
            self.skip()
            if self.text.startswith("}", self.pos):
                self.pos += 1
                return out
            key_pos = self.pos
            if self.pos < len(self.text) and self.text[self.pos] in "\"'":
                key = self.string()
            else:
                m = self._IDENT.match(self.text, self.pos)
                if not m:
                    raise self.error("expected a key or '}'")
                key = m.group()
                self.pos = m.end()
            if key in out:
                raise self.error(f"duplicate key {key!r}", key_pos)
            self.skip()
            if not self.text.startswith(":", self.pos):
                raise self.error(f"expected ':' after key {key!r}")
            self.pos += 1
            out[key] = self.value()
            self.skip()
            if self.text.startswith(",", self.pos):
                self.pos += 1
            elif not self.text.startswith("}", self.pos):
                raise self.error("expected ',' or '}'")

    def array(self) -> list[Any]:
        self.pos += 1
        out: list[Any] = []
        while True:
            self.skip()
            if self.text.startswith("]", self.pos):
                self.pos += 1
                return out
            out.append(self.value())
            self.skip()
            if self.text.startswith(",", self.pos):
                self.pos += 1
            elif not self.text.startswith("]", self.pos):
                raise self.error("expected ',' or ']'")


def parse_json5(text: str, path: str = "<string>") -> Any:
    return _Json5Reader(text, path).document()


# --- loading and merging ---


def _leaves(values: dict[str, Any], prefix: str):
    for key, value in values.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            yield from _leaves(value, path + "/")
        else:
            yield path, value


def _get(values: dict[str, Any], path: str) -> Any:
    node: Any = values
    for part in path.split("/"):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def _set(values: dict[str, Any], path: str, value: Any) -> None:
    *parents, last = path.split("/")
    node = values
    for part in parents:
        node = node[part]
    node[last] = value


def zenoh_reason(exc: Exception) -> str:
    """Zenoh's message without its Rust source location and wrapper."""
    text = str(exc)
    m = re.search(r'msg: "((?:[^"\\]|\\.)*)"', text) or re.search(r'Str\("((?:[^"\\]|\\.)*)"\)', text)
    if m:
        return m.group(1).replace('\\"', '"')
    return re.sub(r"\s+at /\S+\.rs:\d+\.?", "", text).strip()


def apply_overlay(conf: Any, overlay: ZenohOverlay) -> None:
    """Merge ``overlay`` over a ``zenoh.Config``: objects key by key, other values whole."""
    current = json.loads(str(conf))

    def merge(values: dict[str, Any], prefix: str) -> None:
        for key, value in values.items():
            path = f"{prefix}{key}"
            if isinstance(value, dict) and isinstance(_get(current, path), dict):
                merge(value, path + "/")
                continue
            try:
                conf.insert_json5(path, json.dumps(value))
            except Exception as exc:  # zenoh.ZError: unknown key, wrong type or variant
                raise ZenohConfigError(overlay.path, path, zenoh_reason(exc)) from None

    merge(overlay.values, "")


def _check_access_control(path: Path, acl: Any) -> None:
    """What Zenoh would only refuse when the session opens: dangling ids in the policies."""
    if not isinstance(acl, dict) or not acl.get("enabled"):
        return
    for part in ("rules", "subjects", "policies"):
        if not isinstance(acl.get(part), list):
            raise ZenohConfigError(path, f"access_control/{part}", "a list is needed when enabled is true")
    ids: dict[str, set[str]] = {}
    for part in ("rules", "subjects"):
        seen: set[str] = set()
        for i, entry in enumerate(acl[part]):
            ident = entry.get("id") if isinstance(entry, dict) else None
            if not isinstance(ident, str) or not ident.strip():
                raise ZenohConfigError(path, f"access_control/{part}[{i}]/id", "a non-empty id is needed")
            if ident in seen:
                raise ZenohConfigError(path, f"access_control/{part}[{i}]/id", f"{ident!r} is repeated")
            seen.add(ident)
        ids[part] = seen
    for i, policy in enumerate(acl["policies"]):
        for part in ("rules", "subjects"):
            names = policy.get(part) if isinstance(policy, dict) else None
            if not isinstance(names, list) or not names:
                raise ZenohConfigError(
                    path, f"access_control/policies[{i}]/{part}", "a non-empty list is needed"
                )
            for j, name in enumerate(names):
                if name not in ids[part]:
                    raise ZenohConfigError(
                        path, f"access_control/policies[{i}]/{part}[{j}]", f"no {part[:-1]} with id {name!r}"
                    )


def load_zenoh_overlay(path: str | Path) -> ZenohOverlay:
    """Read and check a configuration file; raises :class:`ZenohConfigError` naming file and key."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ZenohConfigError(path, "", f"cannot read the Zenoh configuration ({exc.strerror})") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ZenohConfigError(path, "", f"larger than {MAX_FILE_BYTES} bytes; not a configuration file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ZenohConfigError(path, "", f"not UTF-8 text (byte {exc.start})") from None
    values = parse_json5(text, str(path))
    if not isinstance(values, dict):
        raise ZenohConfigError(path, "", "the file must hold one JSON5 object")
    for key in FILE_KEYS:
        value = _get(values, key)
        if value is None:
            continue
        if not isinstance(value, str) or not value:
            raise ZenohConfigError(path, key, "expected the path of a file")
        target = Path(value).expanduser()
        if not target.is_absolute():
            target = (path.parent / target).resolve()
        if not target.is_file():
            raise ZenohConfigError(path, key, f"no such file: {target}")
        _set(values, key, str(target))
    _check_access_control(path, values.get("access_control"))
    from bridge.exposure import ALLOW_KEY, allowances_from_env, check_exposure, parse_allowances

    allow_list = values.pop(ALLOW_KEY, [])
    if not isinstance(allow_list, list):
        raise ZenohConfigError(path, ALLOW_KEY, "expected a list of allowance names")
    allow = parse_allowances(allow_list, f"{path}: {ALLOW_KEY}")
    overlay = ZenohOverlay(path=path, values=values, allow=allow)
    # Every key and value against Zenoh's schema now, not when a process opens its session; and
    # what the file alone exposes (its own listen and connect endpoints, scouting).
    from bridge.transport import zenoh_config

    conf = zenoh_config(check=False)
    apply_overlay(conf, overlay)
    check_exposure(conf, allow | allowances_from_env(), str(path))
    return overlay


ZENOH_CONFIG_HELP = (
    "Zenoh configuration file (JSON5) merged over the built-in one, e.g. TLS certificates and "
    "access control (docs/security.md); relative file paths in it are taken from its folder"
)


def overlay_from_arg(path: str | None, connect: list[str] | tuple[str, ...] = ()) -> ZenohOverlay | None:
    """``--zenoh-config`` of a process: None when not given; raises :class:`ZenohConfigError`.

    ``connect``: the process's ``--connect`` endpoints, checked with the file as its session will
    open (:mod:`bridge.exposure`): a plain connection beyond loopback is refused here, at start-up.
    """
    overlay = load_zenoh_overlay(path) if path else None
    if connect:
        from bridge.transport import zenoh_config

        zenoh_config(mode="client", connect=list(connect), overlay=overlay)
    return overlay
