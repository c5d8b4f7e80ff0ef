"""``sensei plot-reward``: r_sem over an episode with a frame strip, saved as a readable PNG."""

import argparse

import numpy as np
import pytest
from PIL import Image

from sensei.cli.motif import register
from sensei.config import DistillConfig
from sensei.data.reader import episode_ids
from sensei.errors import SenseiError
from sensei.motif import load_reward_model
from sensei.motif.data import load_preferences
from sensei.motif.plot import choose_steps, load_episode
from sensei.motif.relabel import relabel
from sensei.motif.train import train_reward_model
from test_motif_helpers import collect, oracle_pairs, write_label_store, write_synthetic_replay


def _cli(argv):
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(argv)
    return args.func(args)


def _assert_readable_png(path, min_width=600):
    image = Image.open(path)
    assert image.format == "PNG" and image.width >= min_width and image.height >= 300
    pixels = np.asarray(image.convert("L"), np.float32)
    assert pixels.std() > 10  # not blank


def test_choose_steps_keeps_the_ends_and_the_highest_peak():
    r_sem = np.zeros(50, np.float32)
    r_sem[20], r_sem[35] = 5.0, 3.0
    steps = choose_steps(r_sem, 4)
    assert steps == [0, 20, 35, 49]
    assert choose_steps(r_sem[:3], 6) == [0, 1, 2]


def test_plot_of_a_relabelled_synthetic_episode(tmp_path):
    run_dir = tmp_path / "run"
    refs = write_synthetic_replay(run_dir, chunks=2, steps=30, size=24, episode_length=25)
    db = write_label_store(run_dir / "annotations" / "o" / "labels.sqlite", run_dir, oracle_pairs(refs, 80))
    train_reward_model(load_preferences([db]), run_dir / "motif",
                       DistillConfig(epochs=1, channels_max=8, val_fraction=0.2), progress=False)
    with pytest.raises(SenseiError, match="relabel"):
        load_episode(run_dir, episode_ids(run_dir)[1])
    relabel(run_dir, load_reward_model(run_dir / "motif"), progress=False)
    episode = load_episode(run_dir, episode_ids(run_dir)[1])  # spans both chunks: steps 25..49
    assert len(episode.r_sem) == 25 and len(episode.frames) == 25
    assert _cli(["plot-reward", str(run_dir), "--episode", "1", "--steps", "0,5,24"]) == 0
    _assert_readable_png(run_dir / "plots" / "r_sem_episode1.png")
    with pytest.raises(SenseiError, match="has 3 episodes"):
        _cli(["plot-reward", str(run_dir), "--episode", "7"])


@pytest.mark.slow
def test_plot_of_a_keychest_episode_with_a_distilled_reward(tmp_path):
    pytest.importorskip("minihack")
    refs = collect("minihack:KeyChest", tmp_path, steps=4000, chunk_size=500, seed=0)
    db = write_label_store(tmp_path / "annotations" / "oracle" / "labels.sqlite", tmp_path,
                           oracle_pairs(refs, 600, seed=0), meta={"env": "minihack:KeyChest"})
    train_reward_model(load_preferences([db]), tmp_path / "motif",
                       DistillConfig(epochs=3, lr=1e-3, channels_max=16, val_fraction=0.2), progress=False)
    model = load_reward_model(tmp_path / "motif")
    episodes = [load_episode(tmp_path, i, model) for i in episode_ids(tmp_path)]
    with_key = [k for k, episode in enumerate(episodes) if episode.interactions["key_picked_up"].any()]
    assert with_key, "no random KeyChest episode picked up the key; change the seed"
    out = tmp_path / "keychest.png"
    assert _cli(["plot-reward", str(tmp_path), "--episode", str(with_key[0]), "--motif", str(tmp_path / "motif"),
                 "--out", str(out)]) == 0
    _assert_readable_png(out)
