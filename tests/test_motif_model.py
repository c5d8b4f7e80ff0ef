"""R_psi's architecture and the self-describing checkpoint behind ``load_reward_model``."""

import json

import numpy as np
import pytest
import torch

from sensei.errors import SenseiError
from sensei.motif import RewardModel, RewardNet, load_reward_model, save_reward_model
from sensei.motif.model import Architecture, RewardStats


@pytest.mark.parametrize("size", [(16, 16), (80, 80), (120, 96)])
def test_any_input_size_gives_one_reward_per_frame(size):
    net = RewardNet(Architecture(input_size=size, channels_max=16))
    frames = torch.randint(0, 256, (3, *size, 3), dtype=torch.uint8)
    assert net(frames).shape == (3,)
    assert net.arch.channels == (4, 8, 16)


def test_the_vector_branch_changes_the_reward_and_is_required():
    torch.manual_seed(0)
    net = RewardNet(Architecture(input_size=(16, 16), channels_max=8, vector_dim=2))
    frames = torch.randint(0, 256, (2, 16, 16, 3), dtype=torch.uint8)
    with_flag = net(frames, torch.ones(2, 2))
    without = net(frames, torch.zeros(2, 2))
    assert not torch.allclose(with_flag, without)
    with pytest.raises(SenseiError, match="vector"):
        net(frames)


def _saved(tmp_path, vector_dim=0, stats=(0.0, 1.0)):
    torch.manual_seed(1)
    net = RewardNet(Architecture(input_size=(24, 24), channels_max=8, vector_dim=vector_dim))
    save_reward_model(tmp_path, net, {"env": "test:env", "train_view": "main",
                                      "reward_stats": {"mean": stats[0], "std": stats[1], "quantiles": {}}})
    return net


def test_a_checkpoint_loads_from_its_folder_alone_and_gives_the_same_rewards(tmp_path):
    net = _saved(tmp_path, vector_dim=1)
    frames = np.random.default_rng(0).integers(0, 256, (5, 24, 24, 3), dtype=np.uint8)
    vector = np.array([[0.0], [1.0], [0.0], [1.0], [1.0]], np.float32)
    with torch.no_grad():
        expected = net(torch.from_numpy(frames), torch.from_numpy(vector)).numpy()
    model = load_reward_model(tmp_path)
    assert isinstance(model, RewardModel)
    rewards = model.score(frames, vector, normalize=False)
    assert rewards.dtype == np.float32 and rewards.shape == (5,)
    np.testing.assert_allclose(rewards, expected, rtol=1e-5, atol=1e-6)
    assert model.metadata["env"] == "test:env" and model.metadata["input_size"] == [24, 24]
    assert len(model.fingerprint) == 64


def test_score_normalises_with_the_checkpoint_statistics_and_resizes(tmp_path):
    _saved(tmp_path, stats=(2.0, 4.0))
    model = load_reward_model(tmp_path)
    frames = np.random.default_rng(1).integers(0, 256, (4, 24, 24, 3), dtype=np.uint8)
    raw = model.score(frames, normalize=False)
    np.testing.assert_allclose(model.score(frames), (raw - 2.0) / 4.0, rtol=1e-5)
    doubled = frames.repeat(2, axis=1).repeat(2, axis=2)  # 48x48: box-filtered back to the same 24x24
    np.testing.assert_allclose(model.score(doubled, normalize=False), raw, rtol=1e-5, atol=1e-6)


def test_weights_that_do_not_match_the_metadata_are_refused(tmp_path):
    _saved(tmp_path)
    meta = json.loads((tmp_path / "metadata.json").read_text())
    meta["weights_sha256"] = "0" * 64
    (tmp_path / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(SenseiError, match="do not belong together"):
        load_reward_model(tmp_path)
    with pytest.raises(SenseiError, match="not a reward-model checkpoint"):
        load_reward_model(tmp_path / "nothing")


def test_reward_stats_hold_mean_std_and_quantiles():
    stats = RewardStats.of(np.arange(101, dtype=np.float32))
    assert stats.mean == 50.0 and stats.quantiles["0.5"] == 50.0 and stats.quantiles["0.9"] == 90.0
    assert stats.standardize(50.0) == 0.0
    assert np.allclose(stats.standardize(np.array([50.0 + stats.std, 50.0 - 2 * stats.std])), [1.0, -2.0])
    assert np.isclose(RewardStats(mean=3.0, std=0.0).standardize(3.0 + 1e-8), 1.0)  # a constant R_psi: no division by 0
