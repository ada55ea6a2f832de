"""Where a command may write: checked before any work, so no run destroys another's files.

Every command with ``--out`` asks here first. A folder output (:func:`output_dir`) is refused when
it is a file, lies under a file, cannot be created or written, or already holds files of a
previous result: only a command that resumes (``resume_marker``, the file its own earlier run
left) may write into a folder that is not empty, and only into its own kind. A file output
(:func:`output_file`) is refused when it is a folder, lies under a file or its folder cannot be
written; writing a file again is allowed (a table, a manifest or a model is regenerated).
Refusals are :class:`OutputError` (a ValueError: exit 2), naming the option and the path.
"""

from __future__ import annotations

import os
from pathlib import Path

#: Files that do not make a folder "used": editor and OS litter, and our own advisory lock.
IGNORED = frozenset({".DS_Store", ".cosim-run.lock"})


class OutputError(ValueError):
    """An output path a command must not or cannot write; the message names option and path."""


def _first_existing(path: Path) -> Path:
    p = path
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    return p


def _check_reachable(path: Path, option: str) -> None:
    """No file on the way to ``path``, and the first existing folder on it writable."""
    for parent in [*reversed(path.parents)]:
        if parent.exists() and not parent.is_dir():
            raise OutputError(f"{option} {path}: {parent} is a file, not a folder")
    base = _first_existing(path)
    if base.is_dir() and not os.access(base, os.W_OK | os.X_OK):
        raise OutputError(f"{option} {path}: {base} is not writable")


def output_dir(path: str | Path, option: str = "--out", resume_marker: str | None = None) -> Path:
    """``path`` as a folder this command may write (created later by the command).

    Absent or empty: fine. Holding files: only when ``resume_marker`` is given and that file is
    there (this command's own earlier output, which it continues); otherwise refused, naming a
    few of the files, so a previous result is never overwritten.
    """
    path = Path(path)
    _check_reachable(path, option)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{option} {path}: is a file, not a folder")
    if not path.is_dir():
        return path
    if not os.access(path, os.W_OK | os.X_OK):
        raise OutputError(f"{option} {path}: is not writable")
    held = sorted(p.name for p in path.iterdir() if p.name not in IGNORED)
    if not held:
        return path
    if resume_marker is not None and (path / resume_marker).exists():
        return path
    shown = ", ".join(held[:4]) + (f" and {len(held) - 4} more" if len(held) > 4 else "")
    what = f"not this command's ({resume_marker} missing)" if resume_marker else "a previous result"
    raise OutputError(
        f"{option} {path}: already holds files ({shown}): {what}; nothing is overwritten, "
        "give a new or empty folder"
    )


def output_file(path: str | Path, option: str = "--out") -> Path:
    """``path`` as a file this command may (re)write."""
    path = Path(path)
    _check_reachable(path, option)
    if path.is_dir():
        raise OutputError(f"{option} {path}: is a folder, not a file")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{option} {path}: is not writable")
    return path


def output_root(path: str | Path, option: str = "--out") -> Path:
    """``path`` as a folder that collects outputs under names of their own (never overwritten:
    a recording per start time, a subfolder per sweep): reachable, writable, not a file."""
    path = Path(path)
    _check_reachable(path, option)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{option} {path}: is a file, not a folder")
    if path.is_dir() and not os.access(path, os.W_OK | os.X_OK):
        raise OutputError(f"{option} {path}: is not writable")
    return path
