import numpy as np
import pytest

from sensei.config import ReplayConfig
from sensei.data import chunks, reader
from sensei.data.replay import Replay
from sensei.errors import SenseiError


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


def _two_streams(run_dir, frame_every=3):
    """Stream a: episodes 1 (steps 0..13) and 2 (0..8); stream b: episode 3 (0..11). Chunks of 5."""
    replay = Replay(run_dir, ReplayConfig(chunk=5, frame_every=frame_every))
    for stream, episodes in (("a", ((1, 14), (2, 9))), ("b", ((3, 12),))):
        for episode, length in episodes:
            for t in range(length):
                replay.add(stream, _step(t, episode, first=t == 0, last=t == length - 1,
                                         frame_value=10 * episode + t))
    replay.flush()


def test_frame_rows_follow_the_mask():
    assert chunks.frame_rows(np.array([1, 0, 0, 1, 1, 0], bool)).tolist() == [0, -1, -1, 1, 2, -1]
    assert chunks.frame_rows(np.zeros(3, bool)).tolist() == [-1, -1, -1]


def test_read_steps_across_chunks_with_frame_every(tmp_path):
    _two_streams(tmp_path, frame_every=3)
    names = reader.chunk_names(tmp_path)
    assert len(names) == 5 + 3  # stream a: 23 steps, stream b: 12, chunks of 5
    # Stream a's second chunk holds steps 5..9 of episode 1: frames kept at steps 6 and 9.
    second = names[1]
    refs = [f"{second}#1", f"{second}#4", f"{names[4]}#0"]  # episode 1 step 6, step 9; episode 2 step 6
    steps = reader.read_steps(tmp_path, refs, keys=("oracle_score", "step", "episode"), views=("main",))
    assert set(steps) == set(refs)
    assert [int(steps[r].values["step"]) for r in refs] == [6, 9, 6]
    assert [int(steps[r].frames["main"][0, 0, 0]) for r in refs] == [16, 19, 26]
    assert steps[refs[0]].oracle_score == pytest.approx(0.6) and steps[refs[0]].vector is None
    assert set(steps[refs[0]].values) == {"oracle_score", "step", "episode"}
    with pytest.raises(reader.StepReadError, match="not kept"):
        reader.read_steps(tmp_path, [f"{second}#0"], views=("main",))  # step 5
    with pytest.raises(reader.StepReadError, match="no annotation frame 'left'"):
        reader.read_steps(tmp_path, refs[:1], views=("left",))
    found = reader.try_read_steps(tmp_path, [refs[0], f"{second}#99", "nonsense", "replay/x/000000.npz#0"],
                                  views=("main",))
    assert isinstance(found[refs[0]], reader.StepData)
    assert "out of range" in found[f"{second}#99"] and "bad step reference" in found["nonsense"]
    assert "missing" in found["replay/x/000000.npz#0"]


def test_chunks_and_episodes_are_read_whole(tmp_path):
    _two_streams(tmp_path, frame_every=2)
    block = reader.read_chunk(tmp_path, reader.chunk_names(tmp_path)[0], keys=("reward", "interaction/"),
                              views=("main",))
    assert len(block) == 5 and set(block.values) == {"reward", "interaction/key"}
    assert block.kept("main").tolist() == [True, False, True, False, True]
    assert int(block.frames["main"][2][0, 0, 0]) == 12 and block.frames["main"][1] is None

    assert reader.episode_ids(tmp_path) == [1, 2, 3]
    episodes = list(reader.iter_episodes(tmp_path, keys=("reward",), views=("main",)))
    assert [e.episode_id for e in episodes] == [1, 2, 3]
    assert [len(e) for e in episodes] == [14, 9, 12]
    first = episodes[0]  # spans three chunks
    assert first.values["step"].tolist() == list(range(14)) and first.values["reward"].tolist() == list(range(14))
    assert first.kept("main").tolist() == [t % 2 == 0 for t in range(14)]
    assert [int(f[0, 0, 0]) for f in first.frames["main"] if f is not None] == [10 + t for t in range(0, 14, 2)]
    assert set(first.values) == {"reward", "episode", "step"}
    again = reader.load_episode(tmp_path, 2, keys=("reward",), views=("main",))
    assert again.refs == episodes[1].refs and again.values["step"].tolist() == list(range(9))
    with pytest.raises(SenseiError, match="episode 7 is not in"):
        reader.load_episode(tmp_path, 7)


def test_add_step_key_rewrites_one_chunk(tmp_path):
    _two_streams(tmp_path)
    name = reader.chunk_names(tmp_path)[0]
    reader.add_step_key(tmp_path, name, "r_sem", np.arange(5, dtype=np.float32))
    assert reader.read_chunk(tmp_path, name, keys=("r_sem",)).values["r_sem"].tolist() == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="3 values for the 5 steps"):
        reader.add_step_key(tmp_path, name, "r_sem", np.zeros(3))


def _vector_changes(batch):
    """Per sequence: does the vector change between two of its steps (a step that is not the sequence's first)?"""
    vec = batch["vector"][..., 0]
    return np.any(vec[:, 1:] != vec[:, :-1], axis=1)


def test_event_frac_puts_that_share_of_sequences_around_a_vector_change_and_zero_keeps_uniform(tmp_path):
    def fill(replay):
        for episode in range(4):  # _step's vector turns on at t = 6: one change per 40-step episode
            for t in range(40):
                replay.add("s0", _step(t, episode, first=t == 0, last=t == 39))
        return replay

    uniform = fill(Replay(tmp_path / "u", ReplayConfig(chunk=1000), seed=5))
    default = fill(Replay(tmp_path / "d", ReplayConfig(chunk=1000, event_frac=0.0), seed=5))
    a, b = uniform.sample(64, 8), default.sample(64, 8)
    assert all(np.array_equal(a[k], b[k]) for k in a)  # 0 is the uniform sampler, draw for draw
    assert uniform.sample(256, 8)["vector"].size and _vector_changes(uniform.sample(256, 8)).mean() < 0.35
    assert [int(e) for e in uniform._streams["s0"].events()] == [6, 46, 86, 126]  # not the episode starts (t=0)

    hot = fill(Replay(tmp_path / "h", ReplayConfig(chunk=1000, event_frac=0.5), seed=5))
    batch = hot.sample(64, 8)
    changes = _vector_changes(batch)
    assert changes[:32].all()  # the first half: around an event, never at the fresh first step
    assert batch["is_first"][:, 0].all()
    steps = batch["image"][:, :, 0, 0, 0].astype(int)
    # still consecutive replay steps (across an episode's end as uniform sequences may be)
    assert ((np.diff(steps, axis=1) == 1) | ((steps[:, 1:] == 0) & batch["is_first"][:, 1:])).all()
    assert _vector_changes({"vector": batch["vector"][32:]}).mean() < 0.6  # the rest stays uniform


def test_event_last_puts_the_events_in_the_sequences_last_steps(tmp_path):
    """With agent.imag_last only a sequence's last steps start imagination: event_last puts events there."""
    def places(event_last):
        replay = Replay(tmp_path / str(event_last), ReplayConfig(chunk=1000, event_frac=1.0, event_last=event_last),
                        seed=3)
        for episode in range(4):
            for t in range(40):
                replay.add("s0", _step(t, episode, first=t == 0, last=t == 39))
        vec = replay.sample(256, 8)["vector"][..., 0]
        changed = vec[:, 1:] != vec[:, :-1]
        assert changed.any(axis=1).all()
        # the place of each sequence's last change (a sequence may also cross an episode's end: a reset, not an event)
        return set((changed.shape[1] - np.argmax(changed[:, ::-1], axis=1)).tolist())

    assert places(0) == set(range(1, 8))  # anywhere after the first step
    assert places(2) == {6, 7}
    assert places(100) == set(range(1, 8))  # longer than the sequence: anywhere


def test_event_ahead_also_ends_sequences_up_to_k_steps_before_the_event(tmp_path):
    replay = Replay(tmp_path, ReplayConfig(chunk=1000, event_frac=1.0, event_last=2, event_ahead=3), seed=4)
    for t in range(100):  # one episode; the vector turns on at t = 50, the stream's only event
        step = _step(t, 0, first=t == 0)
        step["vector"] = np.array([t >= 50], np.float32)
        replay.add("s0", step)
    steps = replay.sample(512, 8)["image"][:, :, 0, 0, 0].astype(int)  # each step's t
    assert (np.diff(steps, axis=1) == 1).all()
    # the event's place relative to each sequence's last step: in its last 2 steps, or 1-3 steps after it
    assert set((50 - steps[:, -1]).tolist()) == {-1, 0, 1, 2, 3}


def test_event_frac_without_events_samples_uniformly(tmp_path):
    replay = Replay(tmp_path, ReplayConfig(chunk=1000, event_frac=1.0), seed=1)
    for t in range(30):
        step = _step(t, 1, first=t == 0)
        step["vector"] = np.zeros(1, np.float32)
        replay.add("s0", step)
    assert len(replay._streams["s0"].events()) == 0
    assert replay.sample(4, 10)["image"].shape == (4, 10, 64, 64, 3)
