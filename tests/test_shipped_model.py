"""The shipped checkpoint: loads, fits the size limit, is what the model card describes, and is what
``--policy dvdp`` without ``policy_args`` runs."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from policies.checkpoint import CONTENT_HASH_KEY, load_checkpoint, read_checkpoint_meta
from policies.learned import SHIPPED_CHECKPOINT, check_learned_policy

REPO = Path(__file__).resolve().parents[1]
CARD = REPO / "models" / "README.md"


@pytest.fixture(scope="module")
def meta() -> dict:
    assert SHIPPED_CHECKPOINT.is_file(), f"{SHIPPED_CHECKPOINT} is missing"
    return read_checkpoint_meta(SHIPPED_CHECKPOINT)


def test_shipped_checkpoint_is_small_and_loads_as_dvdp_compact(meta):
    assert SHIPPED_CHECKPOINT.stat().st_size <= 20 * 2**20
    model, cfg = load_checkpoint(SHIPPED_CHECKPOINT)  # verifies the content hash
    assert cfg.model == "dvdp_compact" and not model.training
    assert json.loads(meta["shipped"])["dtype"] == "float16"


def test_policy_dvdp_without_arguments_runs_the_shipped_checkpoint():
    cfg = check_learned_policy({})
    assert cfg.checkpoint_path() == SHIPPED_CHECKPOINT and cfg.mirror_average


def test_model_card_describes_this_file(meta):
    card = CARD.read_text()
    # a re-shipped checkpoint needs its card updated: the card names the file's content hash
    assert meta[CONTENT_HASH_KEY] in card
    for section in ("Data", "Training", "Offline metrics", "Closed loop", "Known failure modes"):
        assert re.search(rf"^## {section}", card, re.M), section
