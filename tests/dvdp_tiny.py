"""Shared by the DVDP tests: a tiny configuration (same architecture, CPU-cheap) and one torch thread."""

from __future__ import annotations

import pytest
import torch

TINY = dict(
    input_size=64,
    dla_channels=(4, 8, 16, 16, 32, 32),
    fap_dim=64,
    z_dim=64,
    depth_stride=8,
    fps_points=48,
    sa_npoints=(24, 12),
    sa_nsamples=(8, 8),
    sa_mlps=((16, 16), (32, 32)),
    d_model=32,
    score_hidden=16,
    dec_layers=2,
    dec_heads=2,
    dec_ff=64,
    num_points=8,
)


@pytest.fixture(autouse=True)
def one_torch_thread():
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(prev)
