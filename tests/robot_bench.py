"""`cosim robot up` as a process on a bench, for the tests that join it (its own router)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COSIM = [sys.executable, "-m", "cosim.cli"]


class RobotUp:
    """``cosim robot up ARGS`` until :meth:`stop`; ``endpoint`` is the router it printed."""

    def __init__(self, args: list[str], env: dict[str, str], timeout_s: float = 120.0):
        self.env = env
        self.proc = subprocess.Popen(
            [*COSIM, "robot", "up", *args],
            cwd=ROOT,
            env={**env, "PYTHONUNBUFFERED": "1"},
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self.lines: list[str] = []
        self.endpoint: str | None = None
        deadline = time.monotonic() + timeout_s
        while self.endpoint is None and time.monotonic() < deadline:
            line = self.proc.stdout.readline()  # type: ignore[union-attr]
            if not line:
                break
            self.lines.append(line)
            m = re.match(r"zenoh: its own router at (tcp/127\.0\.0\.1:\d+) ", line)
            self.endpoint = m.group(1) if m else None

    def preflight(self, timeout_s: float = 3.0) -> tuple[dict[str, str], subprocess.CompletedProcess]:
        """``cosim robot preflight`` against it: (row -> OK/FAIL, the completed process)."""
        pf = subprocess.run(
            [*COSIM, "robot", "preflight", "--connect", str(self.endpoint), "--timeout", str(timeout_s)],
            cwd=ROOT,
            env=self.env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        cells = [ln.split() for ln in pf.stdout.splitlines() if ln[:4] in ("OK  ", "FAIL")]
        return {c[1]: c[0] for c in cells if len(c) > 1}, pf

    def stop(self) -> tuple[int, str]:
        """SIGINT (Ctrl-C) to its process group: (exit status, everything it printed)."""
        os.killpg(self.proc.pid, signal.SIGINT)
        rest, _ = self.proc.communicate(timeout=60)
        return self.proc.returncode, "".join(self.lines) + rest
