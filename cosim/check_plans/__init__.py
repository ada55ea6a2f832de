"""``cosim check-plans``: a policy's plans on a recording's camera frames, against what was driven.

The sim-to-real plan check: the policy's own node plans on every N-th colour frame of a recording
(``cosim run``'s or ``cosim robot record``'s), and each plan is compared with the path the robot
then drove (wheel odometry, EKF; ground truth in simulation) and with the expert's plan from the
true dock pose (simulation only). One module per job:

- :mod:`~cosim.check_plans.recording`: reading the recording (strict, streamed) and its first pass
  (odometry, ground truth, phases, the small messages, the images' stamps); :class:`CheckPlansError`,
- :mod:`~cosim.check_plans.feeding`: the policy node built as a run builds it and fed from the
  recording, frame by frame (images paired and decompressed on a second pass),
- :mod:`~cosim.check_plans.scoring`: each plan against the driven paths and the expert's plan, and
  the summary statistics,
- :mod:`~cosim.check_plans.check`: the check itself, :func:`check_plans` (frames chosen, planned,
  scored; the report),
- :mod:`~cosim.check_plans.cli`: the options and the command (exit 0, or 2 on bad input),
- :mod:`~cosim.check_plans.report`: ``check_plans.json``, ``check_plans.md`` and the plots (imported
  when the command writes them).
"""

from __future__ import annotations

from cosim.check_plans.check import CheckResult, check_plans
from cosim.check_plans.cli import add_arguments, command
from cosim.check_plans.feeding import parse_policy_args
from cosim.check_plans.recording import CheckPlansError
from cosim.check_plans.scoring import resampled

__all__ = [
    "CheckPlansError",
    "CheckResult",
    "add_arguments",
    "check_plans",
    "command",
    "parse_policy_args",
    "resampled",
]
