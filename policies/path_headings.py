"""A pose-head path's headings set along its own positions: drivable by turn-then-straight.

The paper's two decoders predict positions and headings independently. Their paths often fail
the skid-steer plausibility rule at the first steps: the first point lies a few centimetres
beside the start while the heading still points ahead, a sideways slide (the expert turns in place
first, and the network blurs that turn into the position sequence). A skid-steer base drives such
a path anyway by turning at each pose to face the next and driving straight to it, which is how
the controller re-times every plan. :func:`headings_along_path` makes the path say so: every
intermediate heading becomes the direction of travel of the step that arrives at it (or its
reverse, where the predicted heading points backwards), the positions and the final heading stay
as predicted. A step then starts with the heading it arrived with and ends facing where it went:
it turns in place, then drives straight, and its direction of travel is the end of its heading
range, which the rule accepts. Only a turn of more than 90 deg between two steps, or a last step
that arrives far from the final heading, can still fail.

FDPE, FDOE and L2 are unchanged by construction; AER is measured on the new headings.
"""

from __future__ import annotations

import numpy as np

#: steps shorter than this keep their predicted heading (the plausibility rule's own minimum move)
MIN_MOVE_M = 0.02


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def headings_along_path(xy: np.ndarray, yaw: np.ndarray, allow_reverse: bool = True) -> np.ndarray:
    """``xy`` (..., Q, 2), ``yaw`` (..., Q) of paths from the origin -> new headings (..., Q).

    Heading k (k < Q) is the direction from point k-1 to point k (point 0: the origin; the reverse
    direction when that is nearer the predicted heading and ``allow_reverse``); the last heading
    is kept; a point reached by a step shorter than :data:`MIN_MOVE_M` keeps its predicted heading.
    """
    xy = np.asarray(xy, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64)
    if xy.shape[:-1] != yaw.shape or xy.shape[-1] != 2:
        raise ValueError(f"headings_along_path: xy {xy.shape} and yaw {yaw.shape} do not match")
    start = np.zeros_like(xy[..., :1, :])
    step = np.diff(np.concatenate([start, xy], axis=-2), axis=-2)[..., :-1, :]  # arriving at 1..Q-1
    chord = np.arctan2(step[..., 1], step[..., 0])
    pred = yaw[..., :-1]
    if allow_reverse:
        back = _wrap(chord + np.pi)
        chord = np.where(np.abs(_wrap(back - pred)) < np.abs(_wrap(chord - pred)), back, chord)
    moved = np.linalg.norm(step, axis=-1) > MIN_MOVE_M
    out = yaw.copy()
    out[..., :-1] = np.where(moved, chord, pred)
    return out
