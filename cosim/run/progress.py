"""Progress of ``cosim run`` and ``cosim suite`` on a terminal: episodes done / total, docked so
far, elapsed, ETA (a tqdm bar on stderr).

Shown only to a person watching: never with ``--json`` (a tool reads that output) and never when
stderr is not a terminal (CI logs, pipes), where a redrawn bar is noise. :func:`progress_wanted`
is that rule; everything else here is a no-op when the bar is off.

Episodes are counted from what the world reports as each one finishes: the lines of
``episodes.jsonl`` in a multi-process run (:meth:`EpisodeProgress.follow`), the world's result
list in-process (:meth:`EpisodeProgress.update_from`).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

log = logging.getLogger(__name__)

#: The bar is redrawn at least this often while an episode runs, so elapsed time keeps moving.
REFRESH_S = 1.0


def progress_wanted(stream: TextIO | None, json_mode: bool) -> bool:
    """Whether to draw a progress bar on ``stream``: a terminal, and not ``--json`` mode."""
    if json_mode or stream is None:
        return False
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty and isatty())
    except (ValueError, OSError):  # a closed or detached stream
        return False


def _terminal_size(stream: TextIO | None) -> tuple[int, int]:
    """(columns, lines) of the terminal, 120 x 24 where it reports none: a pty without a size says
    0 x 0, and tqdm then hides the bar entirely."""
    import os

    try:
        size = os.get_terminal_size(stream.fileno()) if stream is not None else None
    except (AttributeError, ValueError, OSError):  # not a real file, or not a terminal
        size = None
    columns = size.columns if size is not None and size.columns > 0 else 120
    lines = size.lines if size is not None and size.lines > 0 else 24
    return columns, lines


class EpisodeProgress:
    """A tqdm bar over ``total`` episodes; with ``enabled`` False it draws nothing at all."""

    def __init__(self, total: int, *, enabled: bool, stream: TextIO | None = None, desc: str = "") -> None:
        self.total = int(total)
        self.done = 0
        self.docked = 0
        self._bar = None
        self._offset = 0  # bytes of episodes.jsonl already counted
        self._path: Path | None = None
        self._counted_here = 0  # episodes of the current results source already counted
        self._last_refresh = time.monotonic()
        if enabled:
            from tqdm import tqdm

            columns, lines = _terminal_size(stream)
            self._bar = tqdm(
                total=self.total,
                file=stream,
                desc=f"{desc}: " if desc else None,
                unit="episode",
                ncols=columns,
                nrows=lines,
                bar_format="{desc}{n_fmt}/{total_fmt} episodes{postfix} [{elapsed} elapsed, ETA {remaining}]",
            )
            self._bar.set_postfix_str(self._postfix(), refresh=True)

    @property
    def enabled(self) -> bool:
        return self._bar is not None

    def _postfix(self) -> str:
        return f"docked {self.docked}/{self.done}"

    def set_description(self, desc: str) -> None:
        """Names what runs now (the scenario, in a suite)."""
        if self._bar is not None:
            self._bar.set_description_str(f"{desc}: ", refresh=True)

    def set_total(self, total: int) -> None:
        """The number of episodes, once known (compare and sweep count their tasks after parsing)."""
        self.total = int(total)
        if self._bar is not None:
            self._bar.total = self.total
            self._bar.refresh()

    def episode_finished(self, success: bool) -> None:
        self.done += 1
        self.docked += int(bool(success))
        if self._bar is not None:
            self._bar.set_postfix_str(self._postfix(), refresh=False)
            self._bar.update(1)
            self._last_refresh = time.monotonic()

    def start_source(self) -> None:
        """A new run begins (the next scenario of a suite): its results are counted from the start."""
        self._offset = 0
        self._path = None
        self._counted_here = 0

    def update_from(self, results: Sequence[dict[str, Any]]) -> None:
        """Counts the episodes of ``results`` (the world's list, growing) not counted yet."""
        for r in results[self._counted_here :]:
            self.episode_finished(bool(r.get("success")))
        self._counted_here = max(self._counted_here, len(results))
        self.tick()

    def follow(self, results_path: Path) -> None:
        """Counts the complete new lines of ``results_path`` (JSON lines, one finished episode each)."""
        if self._bar is None:
            return
        if self._path != results_path:
            self._path, self._offset = results_path, 0
        try:
            with open(results_path, "rb") as fh:
                fh.seek(self._offset)
                chunk = fh.read()
        except FileNotFoundError:
            chunk = b""
        complete = chunk[: chunk.rfind(b"\n") + 1]  # a line still being written waits for the next call
        self._offset += len(complete)
        for line in complete.splitlines():
            try:
                success = bool(json.loads(line).get("success"))
            except (ValueError, AttributeError):
                log.debug("progress: unreadable line in %s", results_path)
                continue
            self.episode_finished(success)
        self.tick()

    def tick(self) -> None:
        """Redraws now and then, so elapsed time and ETA move between episodes."""
        if self._bar is not None and time.monotonic() - self._last_refresh >= REFRESH_S:
            self._bar.refresh()
            self._last_refresh = time.monotonic()

    def echo(self, text: str, stream: TextIO | None = None) -> None:
        """Prints a line of output (stdout by default) without tearing the bar."""
        import sys

        out = stream if stream is not None else sys.stdout
        if self._bar is None:
            print(text, file=out)
        else:
            from tqdm import tqdm

            tqdm.write(text, file=out)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> EpisodeProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
