"""The learned docking policy: a trained checkpoint (DVDP or any baseline of Table I) as a policy.

Registered as ``dvdp``; the checkpoint's own config names the network (``dvdp``,
``dvdp_compact``, ``centerpose``, ...), so every model trained with ``cosim train`` runs
through the same policy node. Without ``ckpt`` the policy uses the checkpoint shipped with the
project (:data:`SHIPPED_CHECKPOINT`, ``models/README.md`` is its model card).

Planning, the paper's way (``replan_period_s: 0``): one RGB-D frame at the docking request, one
path, executed to the end. Receding horizon (the default, ``replan_period_s: 1.0``; in closed loop
it docks where single-shot planning does not, figures in ``models/README.md``): while the robot approaches
and is still farther than ``replan_min_remaining_m`` from the end of its current plan, the network
runs again every ``replan_period_s`` on the newest frame that shows the dock, and the new path
replaces the old one. Both limits keep every re-plan inside the training distribution: each
training frame shows the dock within 30 deg of the camera's axis (``replan_needs_dock_in_view``:
the plates detector of the acquire phase must see it there, ``plan_max_bearing_deg``; a frame
taken while the robot turns across the approach is skipped), and the nearest training start ends
1.2 m from the docked pose (hence 1.3 m). The first plan obeys the same bearing: while the
controller searches (acquire phase) the policy reports the dock in view only once it is within
``plan_max_bearing_deg``, so the turn does not stop with the dock at the image's edge. Each plan
is stamped with its frame's time and placed by the controller at the odometry pose of that time,
so plans compose with odometry; the last plan, from about 1.3 m, is driven out.

Mirror averaging (``mirror_average``, on by default): the network runs on the frame and on its
left-right mirror (image, camera model and extrinsic mirrored exactly, ``policies.mirror``) in one
batch of two, and the plan is the mean of the two paths. The policy is then exactly left-right
equivariant, a lateral bias of the network cancels, and its independent errors average; it costs
a second sample in the forward pass. ``mirror_average: false`` gives the network's own path, as
in the paper.

Final approach (``final_straight_m``, 0.35 m by default, blended in over the 0.25 m before): the
plan's last metres are moved onto the line of its predicted end pose (``policies.final_approach``):
the network's end heading is accurate to about a degree, the direction of its last predicted
positions only to about five, and the controller drives the positions. ``final_straight_m: 0``
publishes the network's path as is.

Staging (``staging_distance_m``, 1.8 m by default): a path that still turns within its last
``replan_min_remaining_m``, the stretch driven on odometry alone, is replaced by turn, straight line
to a staging pose that far in front of the predicted docked pose on its axis, turn, straight line
in (``policies.final_approach.stage_off_axis_approach``: a skid-steer base slips sideways in
curves, unseen by its wheels); the re-plan from the staging pose faces the dock like the training
frames. ``staging_distance_m: 0`` turns it off.

Kept light: torch is imported only when the node loads the checkpoint.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from policies.registry import register_policy

#: The checkpoint ``--policy dvdp`` uses when the scenario gives no ``policy_args.ckpt``.
SHIPPED_CHECKPOINT = Path(__file__).resolve().parents[1] / "models" / "dvdp_compact.safetensors"


@register_policy(
    "dvdp",
    planner="policies.planners:LearnedPlanner",
    preflight="policies.learned:check_learned_policy",
    checks_args=False,  # the preflight checks them, with the checkpoint
)
@dataclass(frozen=True)
class LearnedPolicyConfig:
    """``ckpt``: a checkpoint file or training folder from ``cosim train`` (default: the shipped one)."""

    ckpt: str = ""
    device: str = "cpu"
    replan_period_s: float = 1.0  # > 0: receding horizon, re-planned this often; 0: single-shot (the paper)
    replan_min_remaining_m: float = 1.3  # no re-plan once the current plan ends closer than this
    replan_needs_dock_in_view: bool = True  # re-plan only on frames where the dock's plates are seen
    plan_max_bearing_deg: float = (
        30.0  # plan only with the dock this near the camera's axis (training starts)
    )
    mirror_average: bool = True  # each plan the mean of the frame's and its mirror image's paths
    final_straight_m: float = 0.35  # the plan's last metres straight along its predicted end heading (0: off)
    staging_distance_m: float = (
        1.8  # path turning in its last replan_min_remaining_m: staged this far out (0: off)
    )

    def checkpoint_path(self) -> Path:
        """``ckpt``, or the shipped checkpoint; ValueError when neither is given nor shipped."""
        if self.ckpt:
            return Path(self.ckpt)
        if not SHIPPED_CHECKPOINT.is_file():
            raise ValueError(
                f"policy dvdp: no policy_args.ckpt and no shipped checkpoint at {SHIPPED_CHECKPOINT}; "
                "train one with `cosim train --policy dvdp_compact ...` and give policy_args: {ckpt: RUN_DIR}"
            )
        return SHIPPED_CHECKPOINT


def check_learned_policy(policy_args: dict) -> LearnedPolicyConfig:
    """Validate ``policy_args`` of ``dvdp`` and load its checkpoint once, before any process starts.

    Raises ``ValueError`` (``CheckpointError`` and ``FileNotFoundError`` included) naming the
    argument or the file and what is wrong: a missing, corrupt or mismatched checkpoint is an
    error of the scenario, not a node that dies after the graph came up.
    """
    from policies.registry import get_policy_config

    cfg = get_policy_config("dvdp", **dict(policy_args))
    if not isinstance(cfg.ckpt, str):
        raise ValueError(f"policy_args.ckpt: expected a path string, got {type(cfg.ckpt).__name__}")
    for flag in ("mirror_average", "replan_needs_dock_in_view"):
        if not isinstance(getattr(cfg, flag), bool):
            raise ValueError(f"policy_args.{flag}: expected true or false, got {getattr(cfg, flag)!r}")
    for name in (
        "replan_period_s",
        "replan_min_remaining_m",
        "plan_max_bearing_deg",
        "final_straight_m",
        "staging_distance_m",
    ):
        value = getattr(cfg, name)
        if isinstance(value, bool) or not isinstance(value, int | float) or not value >= 0:
            raise ValueError(f"policy_args.{name}: expected a number >= 0, got {value!r}")
    path = cfg.checkpoint_path()
    from policies.checkpoint import load_checkpoint

    try:
        load_checkpoint(path)
    except FileNotFoundError as err:
        raise ValueError(f"policy_args.ckpt: {err}") from err
    return cfg
