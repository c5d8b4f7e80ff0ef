"""Acceptance: R_psi distilled from oracle labels on a collected MiniGrid dataset ranks held-out pairs."""

import pytest

from sensei.config import DistillConfig
from sensei.motif import load_reward_model
from sensei.motif.data import apply_split, load_preferences, load_split
from sensei.motif.train import evaluate, train_reward_model
from test_motif_helpers import collect, oracle_pairs, write_label_store

pytest.importorskip("minigrid")
pytest.importorskip("sensei.envs.minigrid")


@pytest.mark.slow
def test_r_psi_from_oracle_labels_ranks_held_out_minigrid_pairs(tmp_path):
    refs = collect("minigrid:DoorKey-5x5", tmp_path, steps=1000, chunk_size=250, seed=0, tile_size=8)
    db = write_label_store(tmp_path / "annotations" / "oracle" / "labels.sqlite", tmp_path,
                           oracle_pairs(refs, 1000, seed=0), meta={"env": "minigrid:DoorKey-5x5"})
    data = load_preferences([db])
    assert data.input_size == (56, 56) and data.vector_dim == 1
    cfg = DistillConfig(epochs=8, lr=1e-3, channels_max=32, val_fraction=0.2, seed=0)
    result = train_reward_model(data, tmp_path / "motif", cfg, progress=False)
    _, val, _ = apply_split(data, load_split(tmp_path / "motif"))
    held_out = evaluate(load_reward_model(tmp_path / "motif").net, val)
    print(f"held-out pairs {len(val)}, accuracy on non-ties {held_out['accuracy']:.3f}, loss {held_out['loss']:.3f}")
    assert held_out["accuracy"] >= 0.85
    assert held_out["accuracy"] == pytest.approx(result.val_accuracy)
    # Pairs of states the model never saw, from new episodes of another seed.
    fresh_dir = tmp_path / "fresh"
    fresh_refs = collect("minigrid:DoorKey-5x5", fresh_dir, steps=300, chunk_size=300, seed=1, tile_size=8)
    fresh_db = write_label_store(fresh_dir / "labels.sqlite", fresh_dir, oracle_pairs(fresh_refs, 400, seed=1))
    unseen = evaluate(load_reward_model(tmp_path / "motif").net, load_preferences([fresh_db]))
    print(f"unseen-state pairs: accuracy on non-ties {unseen['accuracy']:.3f}")
    assert unseen["accuracy"] >= 0.85
