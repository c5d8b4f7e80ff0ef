"""Acceptance: R_psi distilled from oracle labels on a collected MiniGrid dataset ranks held-out pairs."""

import numpy as np
import pytest
from test_motif_helpers import oracle_pairs, write_label_store

from sensei.data.chunks import REPLAY_DIR, StepRef, new_episode_id, save_chunk
from sensei.motif import load_reward_model
from sensei.motif.data import apply_split, load_preferences, load_split
from sensei.motif.train import DistillConfig, evaluate, train_reward_model

pytest.importorskip("minigrid")
pytest.importorskip("sensei.envs.minigrid")


def collect(env_id, run_dir, steps, chunk_size, seed, **env_kwargs):
    """Step ``env_id`` with a uniform random policy and write the replay chunks; returns (ref, score)."""
    from sensei.envs.base import make_env

    env = make_env(env_id, seed=seed, **env_kwargs)
    env.action_space.seed(seed)
    n_actions = env.action_space.n
    obs, info = env.reset(seed=seed)
    action, reward, first, last, terminal = np.zeros(n_actions, np.float32), 0.0, True, False, False
    episode, step_in_episode = new_episode_id(), 0
    refs, buffer = [], []
    for t in range(steps):
        buffer.append({"image": obs["image"], "vector": obs["vector"], "action": action, "reward": reward,
                       "is_first": first, "is_last": last, "is_terminal": terminal, "episode": episode,
                       "step": step_in_episode, "oracle_score": info["oracle_score"],
                       "frame": info["frames"]["main"],
                       **{f"interaction/{k}": v for k, v in info["interactions"].items()}})
        if last:
            obs, info = env.reset()
            action, reward, first, last, terminal = np.zeros(n_actions, np.float32), 0.0, True, False, False
            episode, step_in_episode = new_episode_id(), 0
        else:
            a = env.action_space.sample()
            obs, reward, terminal, truncated, info = env.step(a)
            action = np.eye(n_actions, dtype=np.float32)[a]
            first, last, step_in_episode = False, terminal or truncated, step_in_episode + 1
        if len(buffer) == chunk_size or t == steps - 1:
            rel = f"{REPLAY_DIR}/{seed}/{len(refs) // chunk_size:06d}.npz"
            stacked = {k: np.stack([s[k] for s in buffer]) for k in buffer[0] if k != "frame"}
            chunk = {**stacked, "reward": stacked["reward"].astype(np.float32),
                     "oracle_score": stacked["oracle_score"].astype(np.float32),
                     "episode": stacked["episode"].astype(np.int64), "step": stacked["step"].astype(np.int32),
                     "frame_mask": np.ones(len(buffer), bool),
                     "frames/main": np.stack([s["frame"] for s in buffer])}
            save_chunk(run_dir / rel, chunk)
            refs += [(str(StepRef(rel, i)), float(s["oracle_score"])) for i, s in enumerate(buffer)]
            buffer = []
    return refs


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
