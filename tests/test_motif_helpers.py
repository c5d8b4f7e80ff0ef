"""Helpers for the motif tests: synthetic replays, oracle labels and label stores (shared schema)."""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path

import numpy as np

from sensei.data.chunks import REPLAY_DIR, StepRef, load_chunk, new_episode_id, save_chunk
from sensei.labeling.store import SCHEMA


def synthetic_frame(rng: np.random.Generator, size: int, key: bool, chest: bool) -> np.ndarray:
    """A noisy dark frame with a yellow 'key' square and/or a blue 'chest' square."""
    frame = rng.integers(0, 60, (size, size, 3), dtype=np.uint8)
    side = max(2, size // 5)
    for present, color in ((key, (230, 200, 20)), (chest, (30, 60, 220))):
        if present:
            y, x = rng.integers(0, size - side, 2)
            frame[y:y + side, x:x + side] = color
    return frame


def write_synthetic_replay(run_dir: Path, chunks: int = 3, steps: int = 40, size: int = 32,
                           vector: bool = True, seed: int = 0, frame_every: int = 1,
                           episode_length: int = 20) -> list[tuple[str, float]]:
    """Write a replay whose oracle_score is 1 per visible object (+0.5 when the item flag is set).

    Returns (StepRef string, oracle_score) for every step whose frame is kept.
    """
    rng = np.random.default_rng(seed)
    refs: list[tuple[str, float]] = []
    episode, step_in_episode = 1000, 0
    for seq in range(chunks):
        key = rng.random(steps) < 0.5
        chest = rng.random(steps) < 0.3
        flag = (rng.random(steps) < 0.5).astype(np.float32)
        frames = np.stack([synthetic_frame(rng, size, k, c) for k, c in zip(key, chest)])
        is_first = np.zeros(steps, bool)
        episodes = np.zeros(steps, np.int64)
        step_index = np.zeros(steps, np.int32)
        for t in range(steps):
            if step_in_episode == episode_length:
                episode, step_in_episode = episode + 1, 0
            is_first[t] = step_in_episode == 0
            episodes[t], step_index[t] = episode, step_in_episode
            step_in_episode += 1
        score = key.astype(np.float32) + chest.astype(np.float32) + (0.5 * flag if vector else 0.0)
        mask = np.arange(steps) % frame_every == 0
        from sensei.envs.base import resize

        chunk = {
            "image": np.stack([resize(f, 64) for f in frames]),
            "action": np.zeros((steps, 3), np.float32),
            "reward": np.zeros(steps, np.float32),
            "is_first": is_first, "is_last": np.zeros(steps, bool), "is_terminal": np.zeros(steps, bool),
            "episode": episodes, "step": step_index,
            "oracle_score": score.astype(np.float32),
            "interaction/key": key, "frame_mask": mask, "frames/main": frames[mask],
        }
        if vector:
            chunk["vector"] = flag[:, None]
        rel = f"{REPLAY_DIR}/stream0/{seq:06d}.npz"
        save_chunk(run_dir / rel, chunk)
        refs += [(str(StepRef(rel, t)), float(score[t])) for t in np.flatnonzero(mask)]
    return refs


def oracle_pairs(refs: list[tuple[str, float]], count: int, seed: int = 0) -> list[tuple[str, str, int, int]]:
    """(ref_a, ref_b, canonical label, swapped) by comparing oracle scores; ties -> 2."""
    rng = np.random.default_rng(seed)
    pairs, seen = [], set()
    while len(pairs) < count:
        i, j = rng.choice(len(refs), 2, replace=False)
        if (i, j) in seen:
            continue
        seen.add((i, j))
        (ref_a, score_a), (ref_b, score_b) = refs[i], refs[j]
        label = 0 if score_a > score_b else 1 if score_b > score_a else 2
        pairs.append((ref_a, ref_b, label, int(rng.integers(2))))
    return pairs


def write_label_store(db_path: Path, run_dir: Path, pairs: list[tuple[str, str, object, int]],
                      status: str = "done", meta: dict[str, str] | None = None) -> Path:
    """A label store with the shared schema holding ``pairs`` (ref_a, ref_b, label, swapped)."""
    db_path.parent.mkdir(parents=True, exist_ok=True)
    conn = sqlite3.connect(db_path)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.executescript(SCHEMA)
    values = {"run_dir": str(Path(run_dir).resolve()), "annotator": "oracle", "model": "oracle",
              "prompt": "none", "prompt_version": "0", "views": json.dumps(["main"]), "train_view": "main",
              "env": "synthetic:test", "created": "2025-01-01T00:00:00", **(meta or {})}
    conn.executemany("INSERT INTO meta VALUES (?, ?)", list(values.items()))
    now = time.time()
    for ref_a, ref_b, label, swapped in pairs:
        conn.execute("INSERT INTO pairs (ref_a, ref_b, swapped, status, label, created, updated) "
                     "VALUES (?, ?, ?, ?, ?, ?, ?)", (ref_a, ref_b, swapped, status, label, now, now))
    conn.commit()
    conn.close()
    return db_path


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


def test_helpers_write_a_store_matching_the_shared_schema(tmp_path):
    refs = write_synthetic_replay(tmp_path, chunks=1, steps=8, size=16)
    db = write_label_store(tmp_path / "annotations" / "job" / "labels.sqlite", tmp_path,
                           oracle_pairs(refs, 5))
    conn = sqlite3.connect(db)
    rows = conn.execute("SELECT id, ref_a, ref_b, label FROM pairs WHERE status = 'done' "
                        "AND label IN (0, 1, 2)").fetchall()
    meta = dict(conn.execute("SELECT key, value FROM meta"))
    assert len(rows) == 5 and meta["train_view"] == "main"
    ref = StepRef.parse(rows[0][1])
    assert load_chunk(tmp_path / ref.chunk)["frames/main"].shape == (8, 16, 16, 3)
