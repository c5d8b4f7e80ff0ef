"""Pair sampling from a synthetic collected run folder."""

import numpy as np
import pytest

from fake_vlm_server import make_run
from sensei.data.chunks import load_chunk, save_chunk
from sensei.errors import SenseiError
from sensei.labeling.pairs import index_steps, sample_pairs


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("run")
    make_run(path, episodes=6, episode_len=25, frame_every=2)
    return path


def test_index_keeps_only_steps_with_frames(run_dir):
    index = index_steps(run_dir)
    assert len(index) == 75
    assert index_steps(run_dir, ("main", "left")).refs == []


def test_uniform_pairs_come_from_different_episodes_and_are_distinct(run_dir):
    index = index_steps(run_dir)
    ref_to_i = {r: i for i, r in enumerate(index.refs)}
    pairs = sample_pairs(index, 300, seed=1)
    assert len(pairs) == 300
    keys = {frozenset((p.ref_a, p.ref_b)) for p in pairs}
    assert len(keys) == 300
    for p in pairs:
        assert p.episode_a != p.episode_b
        assert index.episodes[ref_to_i[p.ref_a]] == p.episode_a
        assert index.steps[ref_to_i[p.ref_b]] == p.step_b
    assert 0.35 < np.mean([p.swapped for p in pairs]) < 0.65


def test_sampling_is_seeded_and_a_prefix_stream(run_dir):
    index = index_steps(run_dir)
    assert sample_pairs(index, 50, seed=3) == sample_pairs(index, 50, seed=3)
    assert sample_pairs(index, 50, seed=3) != sample_pairs(index, 50, seed=4)
    assert sample_pairs(index, 120, seed=3)[:50] == sample_pairs(index, 50, seed=3)


def test_identical_frames_are_never_paired(tmp_path):
    make_run(tmp_path, episodes=4, episode_len=25)
    path = tmp_path / "replay/stream0/000000.npz"
    chunk = load_chunk(path)
    chunk["frames/main"][:] = chunk["frames/main"][0]  # episodes 0 and 1 all look the same
    save_chunk(path, chunk)
    index = index_steps(tmp_path)
    same = {r for r, h in zip(index.refs, index.frame_hashes) if h == index.frame_hashes[0]}
    pairs = sample_pairs(index, 400, seed=0)
    assert pairs and not any(p.ref_a in same and p.ref_b in same for p in pairs)


def test_only_as_many_pairs_as_exist(tmp_path):
    make_run(tmp_path, episodes=2, episode_len=3, chunk_len=3)
    pairs = sample_pairs(index_steps(tmp_path), 100, seed=0)
    assert len(pairs) == 9  # 3 x 3 cross-episode pairs


def test_contrastive_pairs_straddle_the_threshold(run_dir):
    index = index_steps(run_dir)
    score = dict(zip(index.refs, index.oracle_scores))
    pairs = sample_pairs(index, 200, seed=0, contrastive=1.0, threshold=0.5)
    assert all((score[p.ref_a] > 0.5) != (score[p.ref_b] > 0.5) for p in pairs)
    # The interesting step is not always a (that would leak the label into the order).
    assert 0.3 < np.mean([score[p.ref_a] > 0.5 for p in pairs]) < 0.7
    uniform = sample_pairs(index, 200, seed=0)
    assert np.mean([(score[p.ref_a] > 0.5) != (score[p.ref_b] > 0.5) for p in uniform]) < 0.8
    with pytest.raises(SenseiError, match="contrastive-threshold"):
        sample_pairs(index, 10, contrastive=1.0, threshold=5.0)
