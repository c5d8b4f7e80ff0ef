import numpy as np
import pytest

from sensei.config import ReplayConfig
from sensei.data import chunks
from sensei.data.replay import Replay


def _step(t, episode, first=False, last=False, frame_value=0):
    return {
        "image": np.full((64, 64, 3), t % 256, np.uint8), "action": np.eye(3, dtype=np.float32)[t % 3],
        "reward": np.float32(t), "is_first": first, "is_last": last, "is_terminal": last,
        "episode": np.int64(episode), "step": np.int32(t), "oracle_score": np.float32(t / 10),
        "interactions": {"key": t == 5}, "oracle": {"dist": float(t)}, "task_rewards": {},
        "frames": {"main": np.full((80, 80, 3), frame_value, np.uint8)},
        "vector": np.array([t > 5], np.float32),
    }


def test_chunks_written_every_chunk_and_on_flush(tmp_path):
    replay = Replay(tmp_path, ReplayConfig(chunk=10, frame_every=3))
    for t in range(25):
        replay.add("s0", _step(t, 1, first=t == 0, frame_value=t))
    assert len(chunks.list_chunks(tmp_path)) == 2
    replay.flush()
    paths = chunks.list_chunks(tmp_path)
    assert [p.name for p in paths] == ["000000.npz", "000001.npz", "000002.npz"]
    first = chunks.load_chunk(paths[0])
    assert first["image"].shape == (10, 64, 64, 3) and first["image"].dtype == np.uint8
    assert first["interaction/key"].tolist() == [t == 5 for t in range(10)]
    assert first["oracle/dist"].tolist() == list(range(10))
    assert first["frame_mask"].tolist() == [t % 3 == 0 for t in range(10)]
    assert first["frames/main"].shape == (4, 80, 80, 3)
    assert chunks.frame_at(first, 6)[0, 0, 0] == 6
    assert chunks.frame_at(first, 7) is None
    last = chunks.load_chunk(paths[2])
    assert last["step"].tolist() == list(range(20, 25))


def test_resume_loads_existing_chunks_and_continues_sequence_numbers(tmp_path):
    replay = Replay(tmp_path, ReplayConfig(chunk=8))
    for t in range(20):
        replay.add("s0", _step(t, 1, first=t == 0))
    replay.flush()
    again = Replay(tmp_path, ReplayConfig(chunk=8))
    assert len(again) == 20
    for t in range(3):
        again.add("s0", _step(t, 2, first=t == 0))
    again.flush()
    assert sorted(p.name for p in chunks.list_chunks(tmp_path)) == [f"{i:06d}.npz" for i in range(4)]


def test_sample_returns_consecutive_sequences(tmp_path):
    replay = Replay(tmp_path, ReplayConfig(chunk=1000), seed=3)
    for stream in ("a", "b"):
        for t in range(50):
            replay.add(stream, _step(t, 1, first=t == 0))
    assert not replay.can_sample(51) and replay.can_sample(50)
    batch = replay.sample(8, 16)
    assert batch["image"].shape == (8, 16, 64, 64, 3)
    assert batch["reward"].shape == (8, 16)
    assert np.all(np.diff(batch["reward"], axis=1) == 1)  # consecutive steps
    assert batch["is_first"][:, 0].all()
    assert set(batch) == {"image", "vector", "action", "reward", "is_first", "is_terminal"}
    with pytest.raises(ValueError):
        replay.sample(2, 60)


def test_capacity_evicts_oldest(tmp_path):
    replay = Replay(tmp_path, ReplayConfig(chunk=1000, capacity=30), seed=0)
    for t in range(50):
        replay.add("a", _step(t, 1, first=t == 0))
    assert len(replay) == 30
    batch = replay.sample(64, 5)
    assert batch["reward"].min() >= 20
