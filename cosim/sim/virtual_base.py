"""The simulated base answering on CAN as a SCOUT Mini: ``cosim run --base can``.

The world process normally obeys ``cmd_vel`` and publishes ``odom`` itself (the *direct* base).
With the CAN base it instead behaves like the base's firmware on a CAN bus
(:class:`bridge.hardware.fake_scout.ScoutFirmware`: CAN-mode request, command acceptance, 0.5 s
watchdog, 0x211/0x221/0x311 feedback at their rates, the BMS frame 0x361 with the charger's
current while both charging plates touch) with the motion of the MuJoCo body, and the
robot's own base node (:class:`bridge.hardware.scout_can.ScoutBaseNode`, the process that runs on
the robot) turns ``cmd_vel`` into 0x111 frames and the feedback into ``odom``. The frames travel
between the two processes as ``can_msgs/Frame`` (:mod:`bridge.hardware.can_carrier`).

How frame timing maps onto sim time (lockstep, tick ``dt`` = 20 ms):

* World, tick k (time t_k), before physics: every feedback frame due at t_k is sent, sampled from
  the state at t_k (motion twist and wheel travel of the encoders), stamped t_k. Feedback periods
  must therefore be whole multiples of the tick (the profile's 20 ms is one tick).
* Base node, tick k: sees exactly the frames tagged <= k (so the feedback of t_k) and the
  controller's newest ``cmd_vel``; it stamps ``odom`` t_k and sends its 0x111, tagged k+1.
* World, tick k+1: applies the 0x111 frames in arrival order at t_{k+1}, then steps physics.

So the CAN path adds one tick each way compared with the direct base (the command reaches the
wheels 20 ms later, the odometry is 20 ms older when the controller sees it), about what a real
50 Hz CAN loop adds; both are a function of the tick count, never of wall-clock time.

The odometer is cumulative like the real one: when an episode starts in a new scene the
counters continue from where the previous episode left them (the firmware never sees the robot
being carried), so the base node's odometry has no jump.
"""

from __future__ import annotations

import logging
from typing import Any

import can

from bridge.hardware.fake_scout import ScoutFirmware

log = logging.getLogger(__name__)

BASES = ("direct", "can")


class VirtualScoutBase:
    """A :class:`ScoutFirmware` whose body is the MuJoCo robot of the current episode's world."""

    def __init__(self, tick_dt_s: float, hardware: str | None = None):
        self.firmware = ScoutFirmware.from_profile(hardware)
        for name, period in self.firmware.periods_s.items():
            ticks = period / tick_dt_s
            if abs(ticks - round(ticks)) > 1e-6 or round(ticks) < 1:
                raise ValueError(
                    f"CAN base: feedback period of {name} ({period} s) must be a whole number of "
                    f"ticks ({tick_dt_s} s): frames are sampled at tick boundaries"
                )
        self.world: Any = None
        self._travel_offset = (0.0, 0.0)
        self.frames_in = 0
        self.frames_out = 0

    def attach(self, world: Any) -> None:
        """A new episode's world: the odometer continues from the previous one."""
        if self.world is not None:
            left, right = self.world.wheel_travel()
            self._travel_offset = (self._travel_offset[0] + left, self._travel_offset[1] + right)
        self.world = world

    def receive(self, frame: can.Message, now: float) -> None:
        """One frame from the host at sim time ``now``; an accepted motion command drives the body."""
        self.frames_in += 1
        cmd = self.firmware.receive(frame, now)
        if cmd is not None and self.world is not None:
            # The world's own base emulation does the ramps and the same 0.5 s watchdog at the 2 ms
            # physics step (finer than the tick the firmware sees).
            self.world.set_cmd(cmd.linear_mps, cmd.angular_radps)

    def feedback(self, now: float) -> list[can.Message]:
        """Feedback frames due at ``now``, from the body's state at ``now``."""
        if self.world is None:
            return []
        odo = self.world.odometry()
        left, right = self.world.wheel_travel()
        # The dock's charger: the BMS reports its current once both plates conduct (the robot's base
        # node turns that into battery_state, as on the robot).
        self.firmware.charging = all(self.world.docking_state().plates_touching.values())
        frames = self.firmware.feedback(
            now, odo.v, odo.w, self._travel_offset[0] + left, self._travel_offset[1] + right
        )
        self.frames_out += len(frames)
        return frames


def unsupported_faults(faults: tuple | list) -> list[str]:
    """Faults the CAN base cannot carry: they edit the published odometry, which the base node computes.

    Wheel scale errors, the yaw-rate bias and slip act on the encoders, so they reach the CAN
    odometer; a random-walk drift or a believed-start offset has no wheel-travel equivalent.
    """
    out = []
    for i, f in enumerate(faults):
        kind = getattr(f, "kind", None)
        params = getattr(f, "params", None)
        if kind == "pose_drift":
            out.append(f"faults[{i}] (pose_drift): an odometry origin offset has no CAN equivalent")
        elif kind == "odometry" and (
            getattr(params, "drift_xy_m_sqrt_s", 0.0) or getattr(params, "drift_yaw_deg_sqrt_s", 0.0)
        ):
            out.append(f"faults[{i}] (odometry drift_*): a random-walk drift has no CAN equivalent")
    return out
