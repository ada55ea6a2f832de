"""The paper's tables from an eval result: rows matched by model, intervals, the ranking's tau."""

from __future__ import annotations

import json

import pytest

from cosim.cli import main as cosim_main
from learning import tables as T


def _row(model: str, sr: float, n: int = 200, mirror: bool = False) -> dict:
    return dict(name=model, model=model, ckpt=f"{model}.safetensors", mirror_average=mirror, n=n,
                l2_m=0.05, aer_deg=5.0, fdpe_m=0.05, fdoe_deg=5.0, sr_pct=sr)  # fmt: skip


def test_tables_put_the_paper_beside_ours_and_rank_them(tmp_path):
    # our SRs in the paper's order except PVN3D and Hoang swapped: tau = (9 - 1) / 10 = 0.8
    methods = [_row("dvdp_compact", 60.0), _row("centerpose_compact", 10.0), _row("anygrasp_compact", 20.0),
               _row("pvn3d_compact", 40.0), _row("hoang_compact", 30.0), _row("dvdp_no_ar_compact", 50.0),
               _row("dvdp_compact_kinematic", 80.0), _row("dvdp_compact", 99.0, mirror=True)]  # fmt: skip
    ev = tmp_path / "eval.json"
    ev.write_text(json.dumps({"split": "eval", "n_samples": 200, "methods": methods}))
    out = tmp_path / "tables.md"
    assert cosim_main(["tables", str(ev), "--out", str(out)]) == 0
    text = out.read_text()
    t1, t2, extra = text.split("### ")[1:]
    assert "Kendall tau of our SR ranking against the paper's: 0.80 over 5 methods" in t1
    ours = "| DVDP | 0.050 m | 5.0° | 0.0500 m | 5.0° | 60.0% | 53.1-66.5% "
    assert ours + "| 0.044 m | 4.6° | 0.0445 m | 4.5° | 73.2% |" in t1
    assert "w/o Decoder" in t2 and "w/o CrossAtt" not in t2 and "over 2 methods" in t2
    assert (
        "dvdp_compact_kinematic | " in extra and "99.0%" not in text
    )  # mirror-averaged rows are not the paper's


def test_a_result_that_cannot_fill_the_tables_is_named(tmp_path, capsys):
    ev = tmp_path / "eval.json"
    ev.write_text(json.dumps({"methods": [_row("centerpose_compact", 10.0)]}))
    assert cosim_main(["tables", str(ev), "--out", str(tmp_path / "t.md")]) == 2
    assert "no DVDP row" in capsys.readouterr().err
    ev.write_text(json.dumps({"methods": [_row("dvdp", 10.0), _row("dvdp_compact", 20.0)]}))
    with pytest.raises(T.TablesError, match="two checkpoints of DVDP"):
        T.write_tables(ev, tmp_path / "t.md")
    ev.write_text("{not json")
    with pytest.raises(T.TablesError, match="not a readable eval result"):
        T.write_tables(ev, tmp_path / "t.md")
    with pytest.raises(T.TablesError, match="not a file"):
        T.write_tables(tmp_path, tmp_path / "t.md")
