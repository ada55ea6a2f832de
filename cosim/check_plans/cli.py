"""The command line of ``cosim check-plans``: its options and the command (exit 0, or 2 on bad input)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from cosim.check_plans.check import check_plans
from cosim.check_plans.feeding import parse_policy_args
from cosim.check_plans.recording import CheckPlansError


def add_arguments(parser: Any) -> None:
    """The options of ``cosim check-plans``."""
    parser.add_argument(
        "recording", metavar="RECORDING.mcap", help="the recording (cosim run or cosim robot record)"
    )
    parser.add_argument(
        "--policy", required=True, help="registered policy to plan with (expert | marker | dvdp | ...)"
    )
    parser.add_argument(
        "--policy-arg",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="one of the policy's arguments (its policy_args), e.g. ckpt=runs/train/best.safetensors; "
        "repeatable; VALUE is read as a YAML scalar",
    )
    parser.add_argument(
        "--every", type=int, default=1, metavar="N", help="plan on every N-th colour frame (default 1: all)"
    )
    parser.add_argument(
        "--out",
        metavar="DIR",
        help="output folder for check_plans.json, check_plans.md and plots/ "
        "(default: a new runs/check-plans-NAME-YYYYmmdd-HHMMSS-xxxxxx)",
    )
    parser.add_argument(
        "--namespace", default="scout", help="robot namespace of the recording's topics (default scout)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar over the frames")


def command(args: Any) -> int:
    """``cosim check-plans``: exit 0 with the report written, 2 on bad input."""
    from cosim.check_plans.report import OUT_MD, write_report
    from cosim.run.progress import progress_wanted

    try:
        policy_args = parse_policy_args(args.policy_arg)
        result = check_plans(
            args.recording,
            args.policy,
            policy_args,
            every=args.every,
            namespace=args.namespace,
            progress=not args.no_progress and progress_wanted(sys.stderr, False),
        )
    except CheckPlansError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
    else:
        from cosim.run.command import new_run_dir

        out = new_run_dir(Path("runs"), f"check-plans-{Path(args.recording).stem}")
    write_report(result, out)
    s = result.report["summary"]
    print(f"{s['planned']} plans checked, {s['failed']} failed, {s['skipped']} skipped: {out / OUT_MD}")
    return 0
