"""Which policy the robot runs: a launch file's policy node parameters, checked before any process starts."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def robot_policy_params(params: dict[str, Any], policy: str | None = None, ckpt: str | None = None) -> dict:
    """The policy node's parameters with ``policy`` (and ``ckpt`` as ``policy_args.ckpt``) put in,
    each checked as the policy process would check it (``cosim robot up --policy/--ckpt``).

    ValueError naming the option: an unknown policy, one that reads the simulator's oracle (a
    robot has none), a checkpoint that is missing or does not load, a checkpoint for a policy that
    takes none.
    """
    from policies.registry import policy_names, reads_oracle

    name = policy or str(params.get("policy", ""))
    if name not in policy_names():
        raise ValueError(f"--policy: unknown policy {name!r} (one of {', '.join(policy_names())})")
    if reads_oracle(name):
        raise ValueError(
            f"--policy: {name!r} reads the simulator's oracle (the true dock pose), which a robot has not"
        )
    args = dict(params.get("policy_args") or {})
    if ckpt is not None:
        args["ckpt"] = str(Path(ckpt).resolve())
    if name == "dvdp":
        from policies.learned import check_learned_policy

        try:
            check_learned_policy(args)
        except ValueError as err:
            raise ValueError(f"--ckpt: {err}" if ckpt is not None else str(err)) from err
    elif ckpt is not None:
        raise ValueError(f"--ckpt: policy {name!r} takes no checkpoint")
    return {**params, "policy": name, "policy_args": args}
