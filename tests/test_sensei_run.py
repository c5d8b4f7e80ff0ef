"""A tiny SENSEI exploration run: R_psi scores every real step, the world model learns to predict it."""

import numpy as np
import pytest

pytest.importorskip("minigrid")

from sensei.config import load_config  # noqa: E402
from sensei.data import chunks  # noqa: E402
from sensei.errors import ConfigError  # noqa: E402
from sensei.run import TrainingRun  # noqa: E402
from sensei.utils import read_jsonl  # noqa: E402


def brightness(frames, vector):
    """A stand-in R_psi: mean brightness of the frame plus the carrying flag."""
    return frames.reshape(len(frames), -1).mean(1) / 64.0 + vector[:, 0]


def test_r_sem_head_learns_the_stored_semantic_reward(tmp_path):
    calls = []

    def scorer(frames, vector):
        calls.append(len(frames))
        return brightness(frames, vector)

    cfg = load_config("debug", ["env.id=minigrid:DoorKey-5x5", "env.max_steps=50", "env.num_envs=2",
                                "behavior.name=sensei", "run.steps=480", "run.prefill=64", "run.log_every=64",
                                "agent.train_ratio=16", "run.progress=false"])
    TrainingRun(cfg, tmp_path, scorer=scorer).run()
    # One batched call per vector step (both envs at once), plus one per reset.
    assert max(calls) == 2
    logs = [r for r in read_jsonl(tmp_path / "metrics.jsonl") if "train/wm/r_sem" in r]
    losses = [r["train/wm/r_sem"] for r in logs]
    # Twohot NLL over 255 bins starts at log(255) = 5.54 (zero-initialised head) and falls steadily.
    half = len(losses) // 2
    assert len(losses) >= 4 and losses[-1] < losses[0] - 0.3
    assert np.mean(losses[half:]) < np.mean(losses[:half])
    for path in chunks.list_chunks(tmp_path):
        chunk = chunks.load_chunk(path)
        mask = chunk["frame_mask"]
        np.testing.assert_allclose(chunk["r_sem"][mask], brightness(chunk["frames/main"], chunk["vector"][mask]),
                                   rtol=1e-5)


def test_semantic_behaviours_need_a_reward_model(tmp_path):
    cfg = load_config("debug", ["behavior.name=sensei"])
    with pytest.raises(ConfigError, match="motif.checkpoint"):
        TrainingRun(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_r_psi_is_raw_and_clipped_for_authors_and_standardised_for_paper(tmp_path):
    import torch

    from sensei.motif import RewardNet, save_reward_model
    from sensei.motif.model import Architecture

    net = RewardNet(Architecture(input_size=(24, 24), channels_max=8))
    with torch.no_grad():
        net.head[-1].bias.fill_(150.0)  # raw R_psi around 150, beyond the MiniHack clip of 100
    save_reward_model(tmp_path / "motif", net, {"env": "minigrid:DoorKey-5x5", "train_view": "main",
                                                "reward_stats": {"mean": 150.0, "std": 10.0, "quantiles": {}}})
    frames = np.random.default_rng(0).integers(0, 256, (4, 24, 24, 3), dtype=np.uint8)
    with torch.no_grad():
        raw = net(torch.from_numpy(frames)).numpy()
    assert (raw > 100.0).all()
    scores = {}
    for variant in ("authors", "paper"):
        cfg = load_config("debug", ["behavior.name=sensei", f"behavior.variant={variant}",
                                    f"motif.checkpoint={tmp_path / 'motif'}", "agent.device=cpu"])
        scores[variant] = TrainingRun(cfg, tmp_path / variant).scorer.score(frames, None)
    np.testing.assert_allclose(scores["authors"], np.full(4, 100.0))
    np.testing.assert_allclose(scores["paper"], (raw - 150.0) / 10.0, rtol=1e-4, atol=1e-4)


def test_a_switch_stuck_in_go_mode_is_warned_about(tmp_path, capsys):
    # R_psi = -5 everywhere: the raw r_sem return never reaches the authors' threshold max(1, P90 - P5).
    cfg = load_config("debug", ["env.id=minigrid:DoorKey-5x5", "env.max_steps=50", "behavior.name=sensei",
                                "behavior.variant=authors", "run.steps=400", "run.prefill=64",
                                "run.log_every=64", "agent.train_ratio=16", "run.progress=false"])
    TrainingRun(cfg, tmp_path, scorer=lambda frames, vector: np.full(len(frames), -5.0)).run()
    fractions = [r["train/expl/sensei/explore_fraction"] for r in read_jsonl(tmp_path / "metrics.jsonl")
                 if "train/expl/sensei/explore_fraction" in r]
    assert len(fractions) >= 3 and max(fractions) == 0.0
    err = capsys.readouterr().err
    assert err.count("stayed in 'go' mode") == 1 and "behavior.threshold=quantile" in err
