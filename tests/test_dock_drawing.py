"""The dock drawing is the dock the simulation builds, and its sheets are A4 at the stated scale."""

from __future__ import annotations

import re

import numpy as np
import pytest

from cosim.sim.dock_drawing import dock_spec, main


def test_the_drawing_has_the_simulated_docks_dimensions():
    """Measured on the compiled MuJoCo scene, not on the constants the drawing reads."""
    import mujoco

    from cosim.sim.scenes import build_scene

    build = build_scene("empty", 0, {"textures": False, "lighting": False, "clutter": 0})
    m = build.model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)

    def geom(name: str) -> tuple[np.ndarray, np.ndarray]:
        gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
        return m.geom_size[gid] * 1000.0, d.geom_xpos[gid] * 1000.0

    spec = dock_spec()
    body, _ = geom("dock_body")
    assert (2 * body[1], 2 * body[2], 2 * body[0]) == pytest.approx((spec.width, spec.height, spec.depth))
    (plate_l, pos_l), (_, pos_r) = geom("dock_contact_l"), geom("dock_contact_r")
    assert (2 * plate_l[1], 2 * plate_l[2], 2 * plate_l[0]) == pytest.approx(
        (spec.plate_width, spec.plate_height, spec.plate_proud)
    )
    assert np.linalg.norm(pos_l[:2] - pos_r[:2]) == pytest.approx(spec.plate_spacing)
    assert pos_l[2] == pytest.approx(spec.plate_centre_z) and pos_r[2] == pytest.approx(spec.plate_centre_z)
    tag, tag_pos = geom("dock_tag")
    assert 2 * tag[1] == pytest.approx(spec.tag_with_quiet_zone)
    assert tag_pos[2] == pytest.approx(spec.tag_centre_z)


def test_the_sheets_are_a4_and_the_table_lists_every_dimension(tmp_path, capsys):
    assert main(["--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "| housing width x height x depth | 500 x 450 x 150 mm |" in out
    boxes = {}
    for name in ("dock_drawing.pdf", "dock_tag.pdf"):
        raw = (tmp_path / name).read_bytes()
        box = re.search(rb"/MediaBox \[\s*0 0 ([\d.]+) ([\d.]+)\s*\]", raw)
        assert box is not None, name
        boxes[name] = tuple(round(float(v)) for v in box.groups())
    assert boxes == {"dock_drawing.pdf": (842, 595), "dock_tag.pdf": (595, 842)}  # A4 in points
    assert (tmp_path / "dock_drawing.png").stat().st_size > 10_000
