"""The paper's Tables I and II from a ``cosim eval`` result, our rows beside the paper's.

``cosim tables EVAL.json --out FILE.md`` reads what ``cosim eval`` wrote (``eval.json``: one method
per checkpoint, each named by its model) and writes both tables in the paper's layout: each of our
rows with the Wilson 95 % interval of its SR, the paper's row beside it, and the Kendall tau
between our SR ranking and the paper's over the rows both have. Rows whose model is not one of the
paper's (the kinematic head, say) follow in a third table, against our DVDP row.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from learning import metrics as M
from learning.evaluate import PAPER_TABLE_I, PAPER_TABLE_II

#: our model names -> the paper's method names
PAPER_NAMES = {
    "dvdp": "DVDP",
    "dvdp_compact": "DVDP",
    "centerpose": "CenterPose",
    "centerpose_compact": "CenterPose",
    "anygrasp": "AnyGrasp",
    "anygrasp_compact": "AnyGrasp",
    "pvn3d": "PVN3D",
    "pvn3d_compact": "PVN3D",
    "hoang": "Hoang et al.",
    "hoang_compact": "Hoang et al.",
    "dvdp_no_crossatt": "w/o CrossAtt",
    "dvdp_no_crossatt_compact": "w/o CrossAtt",
    "dvdp_no_ar": "w/o Decoder",
    "dvdp_no_ar_compact": "w/o Decoder",
}


#: an eval.json of 16 checkpoints on 2,000 samples is about 20 MB
MAX_EVAL_BYTES = 512 * 2**20


class TablesError(ValueError):
    """An eval result that cannot fill the tables (names the file and the problem)."""


def kendall_tau(ours: list[float], paper: list[float]) -> float | None:
    """Kendall's tau-b of two score lists (None with fewer than two rows or no spread)."""
    if len(ours) < 2:
        return None
    from scipy.stats import kendalltau

    tau = kendalltau(ours, paper).statistic
    return None if tau != tau else float(tau)  # NaN: a list without spread


def _cell(r: dict[str, Any]) -> list[str]:
    return [f"{r['l2_m']:.3f} m", f"{r['aer_deg']:.1f}°", f"{r['fdpe_m']:.4f} m", f"{r['fdoe_deg']:.1f}°"]


def _table(title: str, rows: list[tuple[str, dict, dict | None]]) -> list[str]:
    head = (
        "| Method | L2 Dis. ↓ | AER ↓ | FDPE ↓ | FDOE ↓ | SR ↑ | SR 95 % CI "
        "| paper: L2 Dis. | AER | FDPE | FDOE | SR |"
    )
    out = [f"### {title}", "", head, "|---" + "|:-:" * 11 + "|"]
    for name, ours, paper in rows:
        lo, hi = M.wilson_interval(round(ours["sr_pct"] * ours["n"] / 100.0), int(ours["n"]))
        p = _cell(paper) + [f"{paper['sr_pct']:.1f}%"] if paper else ["–"] * 5
        out.append(
            "| "
            + " | ".join([name, *_cell(ours), f"{ours['sr_pct']:.1f}%", f"{lo:.1f}-{hi:.1f}%", *p])
            + " |"
        )
    paired = [(o["sr_pct"], p["sr_pct"]) for _, o, p in rows if p]
    tau = kendall_tau([a for a, _ in paired], [b for _, b in paired])
    out += ["", f"Kendall tau of our SR ranking against the paper's: {'–' if tau is None else f'{tau:.2f}'} "
            f"over {len(paired)} methods.", ""]  # fmt: skip
    return out


def paper_tables(result: dict[str, Any], where: str = "eval.json") -> str:
    """Markdown of Tables I and II (and the rows the paper does not have) from an eval result."""
    methods = [m for m in result.get("methods", []) if not m.get("mirror_average")]
    if not methods:
        raise TablesError(f"{where}: no methods (run cosim eval with the checkpoints first)")
    by_paper: dict[str, dict] = {}
    extra = []
    for m in methods:
        name = None if m.get("headings_along_path") else PAPER_NAMES.get(m.get("model", ""))
        if name is None:
            extra.append(m)
        elif name in by_paper:
            raise TablesError(f"{where}: two checkpoints of {name} ({by_paper[name]['ckpt']}, {m['ckpt']})")
        else:
            by_paper[name] = m
    if "DVDP" not in by_paper:
        raise TablesError(f"{where}: no DVDP row (a dvdp or dvdp_compact checkpoint)")
    n = result.get("n_samples", methods[0]["n"])
    lines = [
        f"## Offline results on split `{result.get('split', 'eval')}` ({n} samples)",
        "",
        "Each row's own path (no mirror averaging). The paper's columns are its Tables I and II, on "
        "its own data; SR = FDPE < 0.05 m, FDOE < 5°, collision-free and kinematically plausible.",
        "",
    ]
    t1 = [(k, by_paper[k], PAPER_TABLE_I[k]) for k in PAPER_TABLE_I if k in by_paper]
    t2 = [(k, by_paper[k], PAPER_TABLE_II[k]) for k in PAPER_TABLE_II if k in by_paper]
    lines += _table("Table I: DVDP against the baseline encoders", t1)
    lines += _table("Table II: ablations", t2)
    if extra:
        lines += _table(
            "Beyond the paper", [("DVDP", by_paper["DVDP"], None), *[(m["name"], m, None) for m in extra]]
        )
    return "\n".join(lines)


def write_tables(eval_json: str | Path, out: str | Path) -> Path:
    p = Path(eval_json)
    if not p.is_file():
        raise TablesError(f"{p}: not a file")
    if p.stat().st_size > MAX_EVAL_BYTES:
        raise TablesError(
            f"{p}: {p.stat().st_size} bytes, more than an eval result may be ({MAX_EVAL_BYTES})"
        )
    try:
        result = json.loads(p.read_text())
    except (OSError, ValueError) as err:
        raise TablesError(f"{p}: not a readable eval result ({err})") from None
    text = paper_tables(result, str(p))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text + "\n")
    return out
