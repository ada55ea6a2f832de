"""A config that cannot build a sensible model is refused with the field named, before any work."""

from __future__ import annotations

import json
import math

import pytest

from learning.train import main as train_main
from policies.dvdp import config_from_dict, config_to_dict, get_config, list_models


def test_every_registered_variant_passes_its_own_checks():
    for name in list_models():
        cfg = get_config(name)
        assert config_from_dict(config_to_dict(cfg)) == cfg


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("dec_layers", -1, "dec_layers=-1 must be a whole number >= 1"),
        ("dec_heads", 0, "dec_heads=0 must be a whole number >= 1"),
        ("d_model", 12.5, "d_model=12.5 must be a whole number >= 1"),
        ("sa_mlps", ((16, -2), (3,)), r"sa_mlps=.* must be whole numbers >= 1"),
        ("dla_channels", (), "dla_channels is empty"),
        ("loss_alpha", math.nan, "loss_alpha=nan must be finite"),
        ("loss_beta", -0.1, "loss_beta=-0.1 must be >= 0"),
        ("sigma_ref_m", math.inf, "sigma_ref_m=inf must be finite"),
        ("dropout", 1.0, "dropout=1.0 must be < 1"),
        ("min_depth_m", 9.0, "min_depth_m=9.0 must be below max_depth_m"),
        ("voxel_bounds_m", (1.0, 0.0, -1, 1, 0, 1), "each minimum must be below its maximum"),
        ("uncertainty_pooling", 1, "uncertainty_pooling=1 must be true or false"),
        ("head", 3, "head=3 must be a string"),
    ],
)
def test_a_bad_value_is_refused_naming_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        get_config("dvdp_compact", **{field: value})
    d = config_to_dict(get_config("dvdp_compact"))
    d[field] = list(value) if isinstance(value, tuple) else value
    with pytest.raises(ValueError, match=field):  # a checkpoint's config is held to the same checks
        config_from_dict(d)


def test_train_refuses_a_bad_config_file_before_any_work(tmp_path, capsys):
    cfg = tmp_path / "bad.json"
    cfg.write_text(json.dumps({"dec_layers": -1}))
    out = tmp_path / "run"
    argv = [
        "--data",
        str(tmp_path / "no-data"),
        "--policy",
        "dvdp_compact",
        "--config",
        str(cfg),
        "--out",
        str(out),
    ]
    assert train_main(argv) == 2
    assert "dec_layers" in capsys.readouterr().err
    assert not out.exists()
    cfg.write_text('{"loss_alpha": NaN}')
    assert train_main(argv) == 2
    assert "loss_alpha=nan must be finite" in capsys.readouterr().err
