"""The left-right mirror of a policy batch, exact in geometry: training augmentation and
test-time mirror averaging.

Mirroring the world in the robot's x-z plane (base frame y -> -y) turns a valid docking sample
into another valid one: the dock is symmetric, the expert's path is mirrored with it (y -> -y,
yaw -> -yaw), and the camera sees the horizontally flipped image. For the flipped image to
back-project to exactly the mirrored points, the intrinsics, distortion and extrinsic are
mirrored too:

- pixel u -> W-1-u, so the principal point cx -> W-1-cx (fx, fy, cy unchanged);
- plumb_bob [k1, k2, p1, p2, k3]: the radial terms and p1 are even in x, p2 is odd: p2 -> -p2;
- T_base_camera -> M T N, with M = diag(1,-1,1) the mirror in the base frame and
  N = diag(-1,1,1) the mirror in the optical frame (x right): for a camera on the robot's
  centre line looking straight ahead (the SCOUT Mini's D455) M T N == T.

Training (``cosim train --mirror-prob``) flips samples chosen from the global torch generator, so
a resumed run (which restores that generator) flips the same samples. At inference
:func:`predict_mirror_averaged` runs the network on the frame and on its mirror image and averages
the two paths (the second mirrored back): a network's left-right bias changes sign under the
mirror and cancels, its independent errors average (``docs/learning.md`` has the figures).
"""

from __future__ import annotations

import torch
from torch import Tensor

#: base-frame mirror (y -> -y) and optical-frame mirror (x -> -x)
_M_BASE = torch.diag(torch.tensor([1.0, -1.0, 1.0, 1.0]))
_N_OPTICAL = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0]))
_SIGNED_VIEW = {torch.uint16: torch.int16, torch.uint32: torch.int32}


def mirror_batch(batch: dict[str, Tensor], flip: Tensor) -> dict[str, Tensor]:
    """A copy of ``batch`` with the samples where ``flip`` (B,) bool is set mirrored left-right.

    Fields (those present): ``rgb`` (B,H,W,3), ``depth`` (B,H,W), ``K`` (B,3,3),
    ``dist_coeffs`` (B,5), ``T_base_camera`` (B,4,4), ``path_xy`` (B,Q,2), ``path_yaw`` (B,Q).
    A cached batch (:mod:`learning.cache`) has ``depth`` and ``depth_mirror`` as Omega samples of
    the frame and of its mirror, swapped here, and ``image_hw``, the full width that K's
    principal point mirrors about; its ``rgb`` at the model's size flips as it is (the bilinear
    taps of an image and of its flip are mirror images, so resize and flip commute).
    Other fields pass through unchanged. Mirroring twice gives the batch back exactly.
    """
    B = flip.shape[0]
    if flip.dtype != torch.bool or flip.dim() != 1:
        raise ValueError(f"flip must be a (B,) bool tensor, got {flip.dtype} {tuple(flip.shape)}")
    out = dict(batch)
    if not bool(flip.any()):
        return out

    def where(field: str, mirrored: Tensor, x: Tensor | None = None) -> Tensor:
        x = batch[field] if x is None else x
        if x.shape[0] != B:
            raise ValueError(f"batch['{field}'] has {x.shape[0]} samples, flip has {B}")
        mask = flip.to(x.device).reshape(B, *([1] * (x.dim() - 1)))
        out[field] = torch.where(mask, mirrored, x)
        return out[field]

    width = None
    cached = "depth_mirror" in batch  # a cached batch: Omega of the frame and of its mirror image
    for field in ("rgb",) if cached else ("rgb", "depth"):
        if field in batch:
            x = batch[field]
            width = x.shape[2]
            # raw depth is uint16, which flip and where do not cover: the same bits viewed as
            # signed are flipped and viewed back (bit-exact)
            xs = x.view(_SIGNED_VIEW[x.dtype]) if x.dtype in _SIGNED_VIEW else x
            out[field] = where(field, torch.flip(xs, dims=[2]), xs).view(x.dtype)
    if cached:
        # Omega of the flipped frame is not the flip of Omega (its columns are s//2 + s*i from
        # the other edge), so the cache keeps both and the mirror swaps them
        a, b = batch["depth"], batch["depth_mirror"]
        out["depth"] = where("depth", b, a)
        out["depth_mirror"] = where("depth_mirror", a, b)
    if "image_hw" in batch:
        width = int(batch["image_hw"][0, 1])  # K is the full frame's
    if "K" in batch:
        if width is None:
            raise ValueError("mirroring K needs the image width: batch has neither 'rgb' nor 'depth'")
        K = batch["K"].clone()
        K[:, 0, 2] = (width - 1) - K[:, 0, 2]
        where("K", K)
    if "dist_coeffs" in batch:
        d = batch["dist_coeffs"].clone()
        if d.shape[-1] > 3:
            d[:, 3] = -d[:, 3]  # p2
        where("dist_coeffs", d)
    if "T_base_camera" in batch:
        T = batch["T_base_camera"]
        M, N = _M_BASE.to(T), _N_OPTICAL.to(T)
        where("T_base_camera", M @ T @ N)
    if "path_xy" in batch:
        xy = batch["path_xy"].clone()
        xy[..., 1] = -xy[..., 1]
        where("path_xy", xy)
    if "path_yaw" in batch:
        where("path_yaw", -batch["path_yaw"])
    return out


def predict_mirror_averaged(model: torch.nn.Module, batch: dict[str, Tensor]) -> dict[str, Tensor]:
    """``model.predict`` on ``batch`` and on its mirror in one forward pass, averaged.

    Returns ``xy`` (B,Q,2) and ``cs`` (B,Q,2) (unit cos/sin of the heading) like ``predict``.
    The mirrored half's path is mirrored back (y -> -y, sin -> -sin) before the mean; headings
    are averaged as unit vectors.
    """
    B = next(iter(batch.values())).shape[0]
    mirrored = mirror_batch(batch, torch.ones(B, dtype=torch.bool))
    both = {k: torch.cat([v, mirrored[k]]) if torch.is_tensor(v) and v.dim() else v for k, v in batch.items()}
    out = model.predict(both)
    xy, cs = out["xy"][:B], out["cs"][:B]
    flip = torch.tensor([1.0, -1.0], dtype=xy.dtype, device=xy.device)
    xy = 0.5 * (xy + out["xy"][B:] * flip)
    cs = cs + out["cs"][B:] * flip
    cs = cs / cs.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    return {"xy": xy, "cs": cs}
