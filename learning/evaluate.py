"""Offline evaluation (``cosim eval``): the paper's Table I/II metrics on a dataset split.

Checkpoints are read through :mod:`policies.checkpoint` (the format the policy process loads).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from learning import metrics as M
from learning.cache import open_dataset, splits_present
from learning.data import DockingDataset, make_loader
from policies.checkpoint import CheckpointError, checkpoint_file, dvdp_api, load_checkpoint, resolve_device
from policies.path_headings import headings_along_path

log = logging.getLogger(__name__)

DISPLAY_NAMES = {
    "dvdp": "DVDP",
    "dvdp_compact": "DVDP (compact)",
    "dvdp_no_crossatt": "w/o CrossAtt",
    "dvdp_no_ar": "w/o Decoder",
    "dvdp_kinematic": "DVDP, kinematic head",
    "dvdp_compact_kinematic": "DVDP (compact), kinematic head",
    "dvdp_no_crossatt_compact": "w/o CrossAtt (compact)",
    "dvdp_no_ar_compact": "w/o Decoder (compact)",
    "centerpose_compact": "CenterPose (compact)",
    "anygrasp_compact": "AnyGrasp (compact)",
    "pvn3d_compact": "PVN3D (compact)",
    "hoang_compact": "Hoang et al. (compact)",
    "centerpose": "CenterPose",
    "anygrasp": "AnyGrasp",
    "pvn3d": "PVN3D",
    "hoang": "Hoang et al.",
}


EXPERT_ROW_NAME = "Expert labels (sanity)"

#: the paper's Tables I (comparison) and II (ablation), for the rows beside ours
PAPER_TABLE_I = {
    "DVDP": dict(l2_m=0.044, aer_deg=4.6, fdpe_m=0.0445, fdoe_deg=4.5, sr_pct=73.2),
    "CenterPose": dict(l2_m=0.070, aer_deg=6.2, fdpe_m=0.073, fdoe_deg=5.9, sr_pct=27.1),
    "AnyGrasp": dict(l2_m=0.067, aer_deg=7.3, fdpe_m=0.065, fdoe_deg=6.7, sr_pct=28.9),
    "PVN3D": dict(l2_m=0.055, aer_deg=5.3, fdpe_m=0.057, fdoe_deg=5.6, sr_pct=46.5),
    "Hoang et al.": dict(l2_m=0.051, aer_deg=4.9, fdpe_m=0.047, fdoe_deg=5.0, sr_pct=53.3),
}
PAPER_TABLE_II = {
    "DVDP": dict(l2_m=0.044, aer_deg=4.6, fdpe_m=0.045, fdoe_deg=4.5, sr_pct=73.2),
    "w/o CrossAtt": dict(l2_m=0.064, aer_deg=5.8, fdpe_m=0.064, fdoe_deg=5.9, sr_pct=35.6),
    "w/o Decoder": dict(l2_m=0.048, aer_deg=4.8, fdpe_m=0.047, fdoe_deg=4.7, sr_pct=66.8),
}


def paper_row(name: str = "DVDP", table: dict = PAPER_TABLE_I) -> dict:
    """A row of the paper's table in the layout of ours (no sample count)."""
    return {"name": f"{name} (paper)", **table[name]}


def _to(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


@torch.no_grad()
def predict_dataset(
    model: torch.nn.Module,
    dataset: DockingDataset,
    batch_size: int = 16,
    device: torch.device | str = "cpu",
    progress: bool = False,
    mirror_average: bool = False,
) -> dict[str, np.ndarray]:
    """Predictions for every sample, in dataset order: ``xy`` (N,Q,2), ``yaw`` (N,Q), plus the
    ground truth ``gt_xy``, ``gt_yaw``, ``sample_id`` and the mean ``loss`` (model.loss).
    ``mirror_average``: each path the mean of the frame's and its mirror's (as the policy runs it,
    :func:`policies.mirror.predict_mirror_averaged`)."""
    from tqdm import tqdm

    from policies.mirror import predict_mirror_averaged

    device = torch.device(device)
    model.eval()
    xs, ys, gx, gy, sid, losses, weights = [], [], [], [], [], [], []
    loader = make_loader(dataset, batch_size=batch_size, shuffle=False)
    for batch in tqdm(loader, desc="predict", disable=not progress, leave=False):
        b = _to(batch, device)
        out = predict_mirror_averaged(model, b) if mirror_average else model.predict(b)
        loss, _ = model.loss(b)
        xs.append(out["xy"].float().cpu().numpy())
        ys.append(M.yaw_from_cs(out["cs"].float().cpu().numpy()))
        gx.append(batch["path_xy"].numpy())
        gy.append(batch["path_yaw"].numpy())
        sid.append(batch["sample_id"].numpy())
        losses.append(float(loss))
        weights.append(len(batch["sample_id"]))
    return {
        "xy": np.concatenate(xs),
        "yaw": np.concatenate(ys),
        "gt_xy": np.concatenate(gx),
        "gt_yaw": np.concatenate(gy),
        "sample_id": np.concatenate(sid),
        "loss": float(np.average(losses, weights=weights)),
    }


def score_predictions(
    dataset: DockingDataset,
    pred: dict[str, np.ndarray],
    limits: M.Plausibility = M.Plausibility(),
    margin_m: float = 0.01,
) -> list[dict]:
    """Per-sample metrics, each checked against its own obstacle map."""
    rows = []
    for k, sid in enumerate(pred["sample_id"].tolist()):
        f = dataset.label_fields(sid)
        r = M.sample_metrics(
            pred["xy"][k],
            pred["yaw"][k],
            pred["gt_xy"][k],
            pred["gt_yaw"][k],
            f["obstacle_map"],
            f["map_resolution_m"],
            f["map_origin_xy"],
            limits=limits,
            margin_m=margin_m,
        )
        rows.append({"sample_id": sid, **r})
    return rows


def _sr_interval(r: dict) -> str:
    if "n" not in r or not r.get("n"):
        return "–"
    lo, hi = M.wilson_interval(round(r["sr_pct"] * r["n"] / 100.0), int(r["n"]))
    return f"{lo:.1f}-{hi:.1f}%"


def format_table(rows: Sequence[dict], markdown: bool = False) -> str:
    """The paper's Table I/II layout: Method | L2 Dis. | AER | FDPE | FDOE | SR, and (markdown)
    the Wilson 95 % interval of each SR over its samples."""
    head = ["Method", "L2 Dis. ↓", "AER ↓", "FDPE ↓", "FDOE ↓", "SR ↑"]
    body = [
        [
            r["name"],
            f"{r['l2_m']:.4f} m",
            f"{r['aer_deg']:.2f}°",
            f"{r['fdpe_m']:.4f} m",
            f"{r['fdoe_deg']:.2f}°",
            f"{r['sr_pct']:.1f}%",
        ]
        for r in rows
    ]
    if markdown:
        head, body = [*head, "SR 95 % CI"], [[*b, _sr_interval(r)] for b, r in zip(body, rows, strict=True)]
        lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + [":-:"] * 6) + "|"]
        lines += ["| " + " | ".join(b) + " |" for b in body]
        return "\n".join(lines)
    widths = [max(len(x[i]) for x in [head, *body]) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    sep = "-" * (sum(widths) + 2 * (len(widths) - 1))
    return "\n".join([sep, fmt.format(*head), sep, *[fmt.format(*b) for b in body], sep])


def plot_paths(
    dataset: DockingDataset,
    preds: dict[str, dict[str, np.ndarray]],
    positions: Sequence[int],
    path: Path,
) -> Path:
    """Predicted vs ground-truth paths over each sample's obstacle map (paper Fig. 6 style)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(positions)
    cols = min(n, 4)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 4.0 * rows), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    any_pred = next(iter(preds.values()))
    for ax, k in zip(axes.flat, positions, strict=False):
        sid = int(any_pred["sample_id"][k])
        f = dataset.label_fields(sid)
        om, res, org = f["obstacle_map"], f["map_resolution_m"], f["map_origin_xy"]
        ext = [org[0], org[0] + om.shape[1] * res, org[1], org[1] + om.shape[0] * res]
        ax.imshow(om, origin="lower", extent=ext, cmap="Greys", vmin=0, vmax=1.5, interpolation="nearest")
        gt_xy, gt_yaw = any_pred["gt_xy"][k], any_pred["gt_yaw"][k]
        pts = [gt_xy]

        def draw(xy: np.ndarray, yaw: np.ndarray, color: str, label: str, style: str, ax=ax) -> None:
            xy0 = np.concatenate([[[0.0, 0.0]], xy])
            ax.plot(xy0[:, 0], xy0[:, 1], style, color=color, lw=1.5, label=label, ms=3)
            ax.quiver(xy[:, 0], xy[:, 1], np.cos(yaw), np.sin(yaw), color=color, scale=25, width=0.004)

        draw(gt_xy, gt_yaw, "k", "expert", "-")
        for j, (name, p) in enumerate(preds.items()):
            draw(p["xy"][k], p["yaw"][k], colors[j % len(colors)], name, "--o")
            pts.append(p["xy"][k])
        allp = np.concatenate([[[0.0, 0.0]], *pts])
        lo, hi = allp.min(0) - 0.7, allp.max(0) + 0.7
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.plot([0], [0], "g^", ms=8)
        ax.set_title(f"sample {sid}")
        ax.set_xlabel("x (m, start frame)")
        ax.set_ylabel("y (m)")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def evaluate(
    data_dir: str | Path,
    ckpts: Sequence[str | Path],
    split: str = "eval",
    out_dir: str | Path | None = None,
    batch_size: int = 16,
    device: str = "auto",
    n_plots: int = 4,
    names: Sequence[str] | None = None,
    limits: M.Plausibility = M.Plausibility(),
    margin_m: float = 0.01,
    progress: bool = True,
    print_table: bool = True,
    mirror_average: bool = False,
    headings_along: bool = False,
) -> dict:
    """Score each checkpoint on ``split``; print the table, write eval.json, eval.md, paths.png.

    ``headings_along``: each row gets a twin whose headings are set along its own positions
    (:func:`policies.path_headings.headings_along_path`: positions and final heading as predicted).

    ``mirror_average``: each checkpoint gets a second row, its paths averaged with those of the
    mirrored frame (:func:`policies.mirror.predict_mirror_averaged`, as the ``dvdp`` policy runs).

    The same samples are drawn for every checkpoint. As a check of the data and the rules, the
    expert (ground-truth) paths are scored too: their collision-free and plausible rates should
    be 100 %.
    """
    if not ckpts:
        raise ValueError("evaluate: give at least one checkpoint")
    dev = resolve_device(device)
    if split not in splits_present(data_dir):  # fails early with a clear message on a missing dataset
        raise ValueError(f"evaluate: {data_dir} has no split {split!r} (splits: {splits_present(data_dir)})")
    loaded = [load_checkpoint(c, dev) for c in ckpts]  # fail fast on any bad checkpoint
    if names is not None and len(names) != len(ckpts):
        raise ValueError(f"evaluate: {len(names)} names for {len(ckpts)} checkpoints")
    labels: list[str] = []
    for i, (c, (_, cfg)) in enumerate(zip(ckpts, loaded, strict=True)):
        model_name = dvdp_api().config_to_dict(cfg)["model"]
        label = names[i] if names else DISPLAY_NAMES.get(model_name, model_name)
        if label in labels:
            label = f"{label} [{Path(c).resolve().parent.name}/{Path(c).name}]"
        labels.append(label)

    result: dict[str, Any] = {"data": str(data_dir), "split": split, "methods": []}
    preds: dict[str, dict[str, np.ndarray]] = {}
    gt_rows = None
    runs = [(c, label, m, False) for c, label, m in zip(ckpts, labels, loaded, strict=True)]
    if mirror_average:
        runs += [(c, f"{label} + mirror avg.", m, True) for c, label, m, _ in runs]
    for c, label, (model, cfg), mirrored in runs:
        q = getattr(cfg, "num_points", None)
        ds = open_dataset(data_dir, split, num_points=q)
        if hasattr(ds, "check_model"):
            ds.check_model(cfg.input_size, cfg.depth_stride)
        pred = predict_dataset(model, ds, batch_size, dev, progress, mirror_average=mirrored)
        cfg_dict = dvdp_api().config_to_dict(cfg)
        variants = [(label, pred, False)]
        if headings_along:
            along = {**pred, "yaw": headings_along_path(pred["xy"], pred["yaw"])}
            variants.append((f"{label} + headings along path", along, True))
        for name, p, along_path in variants:
            rows = score_predictions(ds, p, limits, margin_m)
            agg = M.aggregate(rows)
            metas = [ds.label_fields(r["sample_id"])["meta"] for r in rows]
            agg["breakdown"] = M.sr_breakdown(rows, metas)
            result["methods"].append(
                {
                    "name": name,
                    "ckpt": str(checkpoint_file(c)),
                    "model": cfg_dict["model"],
                    "mirror_average": mirrored,
                    "headings_along_path": along_path,
                    "loss": pred["loss"],
                    **agg,
                }
            )
            result["methods"][-1]["per_sample"] = rows
            preds[name] = p
        if gt_rows is None:
            gt_pred = {**pred, "xy": pred["gt_xy"], "yaw": pred["gt_yaw"]}
            gt_rows = M.aggregate(score_predictions(ds, gt_pred, limits, margin_m))
            plot_ds = ds
    result["n_samples"] = result["methods"][0]["n"]
    result["expert_check"] = {k: gt_rows[k] for k in ("collision_free_pct", "plausible_pct")}
    # The labels scored against themselves: errors 0 by construction, SR = the share of labels that
    # pass the collision and plausibility rules (a check of the data and of the rules, not a method).
    result["expert_row"] = {"name": EXPERT_ROW_NAME, "ckpt": None, "model": "expert", "loss": 0.0, **gt_rows}
    result["rules"] = {
        "fdpe_threshold_m": M.FDPE_THRESHOLD_M,
        "fdoe_threshold_deg": M.FDOE_THRESHOLD_DEG,
        "footprint_m": [M.FOOTPRINT_LENGTH_M, M.FOOTPRINT_WIDTH_M],
        "collision_margin_m": margin_m,
        "plausibility": limits.__dict__,
    }
    table = format_table([*result["methods"], result["expert_row"]])
    if print_table:
        print(f"Offline metrics on split '{split}' of {data_dir} ({result['n_samples']} samples)")
        print(table)
        ec = result["expert_check"]
        print(
            f"expert paths: {ec['collision_free_pct']:.1f}% collision-free, "
            f"{ec['plausible_pct']:.1f}% plausible"
        )
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "eval.json").write_text(json.dumps(result, indent=1))
        md = [
            f"# Offline evaluation: split `{split}` of `{data_dir}` ({result['n_samples']} samples)",
            "",
            format_table([*result["methods"], result["expert_row"], paper_row()], markdown=True),
            "",
            "The paper's row is its Table I, on its own data (10,000 virtual samples, 2,000 for "
            "evaluation); ours are on this dataset's eval split.",
            "",
            "SR = FDPE < 0.05 m and FDOE < 5° and collision-free and kinematically plausible "
            "(rules in `learning/metrics.py`). Share of samples meeting each rule:",
            "",
            "| Method | final pose | collision-free | plausible | loss |",
            "|---|:-:|:-:|:-:|:-:|",
            *[
                f"| {m['name']} | {m['final_ok_pct']:.1f}% | {m['collision_free_pct']:.1f}% | "
                f"{m['plausible_pct']:.1f}% | {m['loss']:.4f} |"
                for m in result["methods"]
            ],
            "",
            f"Expert paths: {result['expert_check']['collision_free_pct']:.1f}% collision-free, "
            f"{result['expert_check']['plausible_pct']:.1f}% plausible.",
        ]
        for m in result["methods"]:
            md += ["", f"## SR breakdown: {m['name']}", "", *M.format_breakdown(m["breakdown"])]
        if n_plots > 0:
            n = result["n_samples"]
            positions = sorted({int(round(x)) for x in np.linspace(0, n - 1, min(n_plots, n))})
            plot_paths(plot_ds, preds, positions, out / "paths.png")
            md += ["", "![predicted vs expert paths](paths.png)"]
            result["plot"] = str(out / "paths.png")
        (out / "eval.md").write_text("\n".join(md) + "\n")
    return result


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cosim eval", description="Paper metrics (Table I/II) of checkpoints on a split"
    )
    p.add_argument("--data", required=True, help="render cache (cosim dataset render) or image dataset")
    p.add_argument("--ckpt", required=True, nargs="+", help="checkpoint files or training output directories")
    p.add_argument(
        "--split", default="eval", help="which split of the dataset to score: eval (default) or train"
    )
    p.add_argument("--out", default=None, help="directory for eval.json, eval.md, paths.png")
    p.add_argument("--batch-size", type=int, default=16, help="samples per forward pass (default 16)")
    p.add_argument(
        "--device", default="auto", help="torch device: auto (CUDA when available, else CPU), cpu or cuda"
    )
    p.add_argument("--plots", type=int, default=4, help="number of samples to draw")
    p.add_argument("--name", action="append", default=None, help="table label per checkpoint (repeat)")
    p.add_argument(
        "--mirror-average",
        action="store_true",
        help="one more row per checkpoint: paths averaged with the mirrored frame's, as the dvdp policy runs",
    )
    p.add_argument(
        "--headings-along-path",
        action="store_true",
        help="one more row per row: the headings set along the predicted positions (turn, then straight)",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch intra-op threads (default 1, as cosim train: two fight over 2 shared cores; 0: all)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as the last line of stdout")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (logs only)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.threads < 0:
        print(f"cosim eval: error: --threads must be >= 0, got {args.threads}", file=sys.stderr)
        return 2
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.out:
        from bridge.outputs import OutputError, output_dir

        try:
            output_dir(args.out)  # a previous evaluation's tables are never overwritten
        except OutputError as err:
            print(f"cosim eval: error: {err}", file=sys.stderr)
            return 2
    try:
        res = evaluate(
            args.data,
            args.ckpt,
            split=args.split,
            out_dir=args.out,
            batch_size=args.batch_size,
            device=args.device,
            n_plots=args.plots,
            names=args.name,
            progress=not args.no_progress,
            mirror_average=args.mirror_average,
            headings_along=args.headings_along_path,
        )
    except (FileNotFoundError, CheckpointError, ValueError) as e:
        print(f"cosim eval: error: {e}", file=sys.stderr)
        return 2
    if args.json:
        summary = {k: v for k, v in res.items() if k != "methods"}
        summary["methods"] = [{k: v for k, v in m.items() if k != "per_sample"} for m in res["methods"]]
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":  # pragma: no cover
    logging.basicConfig(level=logging.INFO)
    sys.exit(main())
