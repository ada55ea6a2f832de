"""The physical dock as the simulation builds it: a dimensioned drawing and a 1:1 tag sheet.

    python -m cosim.sim.dock_drawing --out docs/dock       # dock_drawing.pdf/.png, dock_tag.pdf

Every dimension comes from the constants the simulated dock is built from (``cosim.sim.scenes``)
and the robot's charging contacts (``robots/scout_mini/params.yaml``), so a dock built to the
drawing is the dock the policy was trained on. The drawing is to scale (1:5 on A4 landscape); the
tag sheet prints the AprilTag at its true size (A4, 100 %, no "fit to page").
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

A4_LANDSCAPE_IN = (11.69, 8.27)
A4_PORTRAIT_IN = (8.27, 11.69)
MM_PER_IN = 25.4


@dataclass(frozen=True)
class DockSpec:
    """Dock dimensions in millimetres (front view: y across, z up; x out of the face)."""

    width: float
    height: float
    depth: float
    plate_width: float
    plate_height: float
    plate_proud: float
    plate_spacing: float  # centre to centre
    plate_centre_z: float
    tag_black: float  # the tag's black square edge
    tag_with_quiet_zone: float
    tag_centre_z: float

    def rows(self) -> list[tuple[str, str]]:
        """(what, value) of every dimension, for docs/hardware.md's table."""
        return [
            ("housing width x height x depth", f"{self.width:.0f} x {self.height:.0f} x {self.depth:.0f} mm"),
            (
                "charging plates",
                f"{self.plate_width:.0f} x {self.plate_height:.0f} mm, {self.plate_proud:.0f} mm proud",
            ),
            (
                "plate centres",
                f"{self.plate_spacing:.0f} mm apart, {self.plate_centre_z:.0f} mm above the floor",
            ),
            (
                "AprilTag 36h11 id 0",
                f"{self.tag_black:.0f} mm black square "
                f"({self.tag_with_quiet_zone:.0f} mm with the white border)",
            ),
            ("tag centre", f"{self.tag_centre_z:.0f} mm above the floor, on the face's centreline"),
        ]


def dock_spec() -> DockSpec:
    from cosim.sim import scenes
    from robots.scout_mini import load_params

    p = load_params()
    mm = 1000.0
    return DockSpec(
        width=2 * scenes.DOCK_HALF_WIDTH * mm,
        height=scenes.DOCK_HEIGHT * mm,
        depth=scenes.DOCK_DEPTH * mm,
        plate_width=2 * scenes.DOCK_PLATE_HALF[1] * mm,
        plate_height=2 * scenes.DOCK_PLATE_HALF[2] * mm,
        plate_proud=2 * scenes.DOCK_PLATE_HALF[0] * mm,
        plate_spacing=2 * p.charging_contact_y_m * mm,
        plate_centre_z=p.charging_contact_z_m * mm,
        tag_black=scenes.TAG_SIZE * mm,
        tag_with_quiet_zone=scenes.TAG_SIZE * 10 / 8 * mm,
        tag_centre_z=scenes.TAG_CENTER_Z * mm,
    )


def _dimension(ax, a, b, text: str, offset, vertical: bool = False) -> None:
    (x0, y0), (x1, y1) = a, b
    dx, dy = offset
    ax.annotate(
        "", xy=(x0 + dx, y0 + dy), xytext=(x1 + dx, y1 + dy), arrowprops={"arrowstyle": "<->", "lw": 0.7}
    )
    ax.text(
        (x0 + x1) / 2 + dx,
        (y0 + y1) / 2 + dy,
        text,
        ha="center",
        va="center",
        fontsize=7,
        rotation=90 if vertical else 0,
        backgroundcolor="white",
    )


def draw(spec: DockSpec, out: Path) -> list[Path]:
    """The drawing (PDF and PNG) and the tag sheet (PDF) in ``out``; their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from cosim.sim.scenes import _tag_texture

    out.mkdir(parents=True, exist_ok=True)
    scale = 5.0  # drawing mm per paper mm
    fig = plt.figure(figsize=A4_LANDSCAPE_IN)
    w_in, h_in = A4_LANDSCAPE_IN
    ax = fig.add_axes([0.04, 0.1, 0.92, 0.84])  # data units: drawing mm, 1:scale on the paper
    span_x, span_y = 0.92 * w_in * MM_PER_IN * scale, 0.84 * h_in * MM_PER_IN * scale
    ax.set_xlim(-span_x / 2, span_x / 2)
    ax.set_ylim(-120, span_y - 120)
    ax.set_aspect("equal")
    ax.axis("off")
    s, q = spec, spec.tag_with_quiet_zone
    fx, tx = -330.0, 360.0  # centrelines of the front and the top view

    def box(cx: float, x: float, y: float, w: float, h: float, **kw) -> None:
        ax.add_patch(Rectangle((cx + x, y), w, h, **kw))

    # front (the robot's view): y across, z up
    box(fx, -s.width / 2, 0, s.width, s.height, fill=False, lw=1.2)
    for side in (-1, 1):
        cy = side * s.plate_spacing / 2
        box(
            fx,
            cy - s.plate_width / 2,
            s.plate_centre_z - s.plate_height / 2,
            s.plate_width,
            s.plate_height,
            color="#d98c33",
        )
    box(fx, -q / 2, s.tag_centre_z - q / 2, q, q, fill=False, lw=0.8, ls="--")
    box(fx, -s.tag_black / 2, s.tag_centre_z - s.tag_black / 2, s.tag_black, s.tag_black, color="0.2")
    ax.plot([fx - s.width / 2 - 40, fx + s.width / 2 + 40], [0, 0], color="0.4", lw=0.8)
    left, right = fx - s.width / 2, fx + s.width / 2
    _dimension(ax, (left, 0), (right, 0), f"{s.width:.0f}", (0, -35))
    _dimension(ax, (left, 0), (left, s.height), f"{s.height:.0f}", (-35, 0), vertical=True)
    _dimension(
        ax,
        (fx - s.plate_spacing / 2, s.plate_centre_z),
        (fx + s.plate_spacing / 2, s.plate_centre_z),
        f"{s.plate_spacing:.0f}",
        (0, -55),
    )
    _dimension(ax, (right, 0), (right, s.plate_centre_z), f"{s.plate_centre_z:.0f}", (35, 0), vertical=True)
    _dimension(ax, (right, 0), (right, s.tag_centre_z), f"{s.tag_centre_z:.0f}", (75, 0), vertical=True)
    _dimension(
        ax,
        (fx - s.tag_black / 2, s.tag_centre_z + q / 2),
        (fx + s.tag_black / 2, s.tag_centre_z + q / 2),
        f"tag {s.tag_black:.0f}",
        (0, 25),
    )
    plate_left = fx - s.plate_spacing / 2
    _dimension(
        ax,
        (plate_left - s.plate_width / 2, s.plate_centre_z + s.plate_height / 2),
        (plate_left + s.plate_width / 2, s.plate_centre_z + s.plate_height / 2),
        f"{s.plate_width:.0f}",
        (0, 22),
    )
    ax.text(fx, s.height + 110, "front (the robot's view)", ha="center", fontsize=9)
    # top: y across, x out of the face (up the page)
    box(tx, -s.width / 2, 0, s.width, s.depth, fill=False, lw=1.2)
    for side in (-1, 1):
        cy = side * s.plate_spacing / 2
        box(tx, cy - s.plate_width / 2, s.depth, s.plate_width, s.plate_proud, color="#d98c33")
    _dimension(
        ax, (tx - s.width / 2, 0), (tx - s.width / 2, s.depth), f"{s.depth:.0f}", (-35, 0), vertical=True
    )
    ax.annotate(
        f"plates {s.plate_proud:.0f} proud",
        xy=(tx + s.plate_spacing / 2 + s.plate_width / 2, s.depth),
        xytext=(tx + s.width / 2 - 40, s.depth + 70),
        fontsize=7,
        arrowprops={"arrowstyle": "->", "lw": 0.7},
    )
    ax.annotate(
        "robot approaches",
        xy=(tx, s.depth + 20),
        xytext=(tx, s.depth + 260),
        ha="center",
        fontsize=8,
        arrowprops={"arrowstyle": "->"},
    )
    ax.text(tx, s.height + 110, "top", ha="center", fontsize=9)
    fig.text(
        0.04,
        0.04,
        f"Dock, mm, scale 1:{scale:.0f} on A4. Plates conductive (the charger's contacts), the tag "
        "on the face's centreline. Generated from cosim.sim.scenes and robots/scout_mini/params.yaml.",
        fontsize=7,
    )
    paths = [out / "dock_drawing.pdf", out / "dock_drawing.png"]
    fig.savefig(paths[0])
    fig.savefig(paths[1], dpi=110)
    plt.close(fig)
    # The tag at 1:1: an A4 page whose data units are paper millimetres.
    sheet = plt.figure(figsize=A4_PORTRAIT_IN)
    ax = sheet.add_axes([0, 0, 1, 1])
    W, H = A4_PORTRAIT_IN[0] * MM_PER_IN, A4_PORTRAIT_IN[1] * MM_PER_IN
    ax.set_xlim(0, W)
    ax.set_ylim(0, H)
    ax.axis("off")
    ax.imshow(
        _tag_texture(),
        extent=(W / 2 - q / 2, W / 2 + q / 2, H / 2 - q / 2, H / 2 + q / 2),
        interpolation="nearest",
    )
    ax.text(
        W / 2,
        H / 2 - q / 2 - 12,
        f"AprilTag 36h11 id 0: black square {s.tag_black:.0f} mm. Print at 100 %.",
        ha="center",
        fontsize=9,
    )
    paths.append(out / "dock_tag.pdf")
    sheet.savefig(paths[2])
    plt.close(sheet)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="The dock's dimensioned drawing and a 1:1 AprilTag sheet.")
    parser.add_argument("--out", required=True, help="folder for dock_drawing.pdf/.png and dock_tag.pdf")
    args = parser.parse_args(argv)
    from bridge.outputs import OutputError, output_root

    try:
        output_root(args.out)
    except OutputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    spec = dock_spec()
    for path in draw(spec, Path(args.out)):
        print(path)
    for what, value in spec.rows():
        print(f"| {what} | {value} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
