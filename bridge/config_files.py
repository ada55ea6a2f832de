"""Reading a small configuration file (YAML or JSON) with every input bounded before it is parsed.

A launch description or a training config is a few kilobytes. Here one is read only when it is a
regular file (a FIFO or a device is refused before it can block or stream forever), at most
``max_bytes`` (the check runs on the opened file), UTF-8, and, once parsed, nested at most
``max_depth`` deep (YAML anchors included: the value is walked, not the text). Each refusal is a
:class:`ConfigFileError` (a ValueError) naming the file.
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any

MAX_CONFIG_BYTES = 1 << 20
MAX_CONFIG_DEPTH = 32


class ConfigFileError(ValueError):
    """A configuration file that cannot be used; the message names it and why."""


def read_text_bounded(path: str | Path, what: str, max_bytes: int = MAX_CONFIG_BYTES) -> str:
    """The text of a regular file of at most ``max_bytes``; :class:`ConfigFileError` otherwise."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise ConfigFileError(f"{p}: cannot read the {what}: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigFileError(f"{p}: the {what} is not a regular file")
        with os.fdopen(fd, "rb", closefd=False) as f:
            raw = f.read(max_bytes + 1)
    finally:
        os.close(fd)
    if len(raw) > max_bytes:
        raise ConfigFileError(f"{p}: the {what} is larger than {max_bytes} bytes")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigFileError(f"{p}: the {what} is not UTF-8 text (byte {exc.start})") from None


def check_depth(value: Any, where: str, max_depth: int = MAX_CONFIG_DEPTH) -> None:
    """:class:`ConfigFileError` when ``value`` nests mappings and lists deeper than ``max_depth``."""
    stack: list[tuple[Any, int]] = [(value, 1)]
    seen: set[int] = set()
    while stack:
        item, depth = stack.pop()
        if not isinstance(item, dict | list):
            continue
        if depth > max_depth:
            raise ConfigFileError(f"{where}: nested deeper than {max_depth} levels")
        if id(item) in seen:  # a YAML alias: its node was walked already
            continue
        seen.add(id(item))
        children = item.values() if isinstance(item, dict) else item
        stack.extend((child, depth + 1) for child in children)


def load_config(path: str | Path, what: str, max_bytes: int = MAX_CONFIG_BYTES) -> Any:
    """A YAML (``.yaml``/``.yml``, and anything else YAML reads) or JSON (``.json``) file, bounded."""
    import yaml

    text = read_text_bounded(path, what, max_bytes)
    try:
        if Path(path).suffix == ".json":
            value = json.loads(text)
        else:
            value = yaml.safe_load(text)
    except RecursionError:
        raise ConfigFileError(f"{path}: the {what} is nested too deeply to read") from None
    except (yaml.YAMLError, ValueError) as exc:
        raise ConfigFileError(f"{path}: cannot parse the {what} ({type(exc).__name__}: {exc})") from None
    check_depth(value, f"{path}")
    return value
