"""The short head-on expert episode several tests run: a bedroom, 1.3 m in front of the dock."""

from __future__ import annotations


def short_expert(
    name: str, *, seed: int = 5, episodes: int = 1, timeout_s: float = 40, faults: str = ""
) -> str:
    """Scenario YAML of ``episodes`` head-on expert approaches from 1.3 m (small camera, no clutter),
    with ``faults`` (a YAML flow list body) and a pass rule that only the timeout shapes."""
    return f"""
name: {name}
seed: {seed}
episodes: {episodes}
world: {{scene: bedroom, randomize: {{textures: false, lighting: false, clutter: 0}}}}
robot: {{start: {{distance_m: [1.3, 1.3], bearing_deg: [0, 0], heading_deg: [0, 0]}}}}
sensors: {{camera: {{width: 160, height: 120, rate_hz: 5}}}}
policy: expert
faults: [{faults}]
pass: {{success_rate_min: 0.0, timeout_s: {timeout_s}}}
"""
