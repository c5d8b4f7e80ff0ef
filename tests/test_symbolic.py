"""Symbolic observations (env.obs=symbolic), imagination from fewer starts (agent.imag_last), the cpu-evidence preset.

The contract of obs["cells"] on MiniGrid and MiniHack, the cells drawn back as the frame, the one-hot encoder and
the per-cell categorical decoder, and a debug run with symbolic observations through every phase (collect ->
oracle annotation on frames -> distill -> SENSEI explore -> finetune -> eval video -> open-loop and coverage
pictures), interrupted and resumed.
"""

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest
import torch

pytest.importorskip("minigrid")

import sensei  # noqa: E402
from sensei.agent import Agent  # noqa: E402
from sensei.agent.agent import imagination_starts  # noqa: E402
from sensei.agent.nets import (  # noqa: E402
    CellConvDecoder,
    CellConvEncoder,
    CellDecoder,
    CellEncoder,
    ConvDecoder,
    ConvEncoder,
)
from sensei.cli import main  # noqa: E402
from sensei.config import load_config  # noqa: E402
from sensei.envs.base import check_contract, draw_cells, make_env  # noqa: E402
from sensei.errors import ConfigError, EnvError  # noqa: E402

MINIGRID = "minigrid:DoorKey-5x5"


def _symbolic_envs():
    envs = [MINIGRID]
    try:
        import nle  # noqa: F401
        envs.append("minihack:KeyChest")
    except ImportError:
        pass
    return envs


@pytest.mark.parametrize("env_id", _symbolic_envs())
def test_cells_follow_the_contract_and_draw_back_as_the_frame(env_id):
    env = make_env(env_id, obs="symbolic")
    space = env.observation_space["cells"]
    assert space.dtype == np.uint8 and len(space.shape) == 2
    obs, info = env.reset(seed=3)
    rng = np.random.default_rng(0)
    kinds = set()
    for step in range(400):
        check_contract(env, obs, info)
        assert space.contains(obs["cells"])
        kinds.update(np.unique(obs["cells"]).tolist())
        if step % 20 == 0:  # the ids carry the whole frame: drawn back they are the annotation frame exactly
            np.testing.assert_array_equal(draw_cells(env_id, obs["cells"]), info["frames"]["main"])
        obs, _, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
        if terminated or truncated:
            obs, info = env.reset()
    assert len(kinds) >= 4  # walls, floor, unseen / stone, the agent or a door at least
    assert int(space.high.max()) + 1 <= 64  # a small vocabulary
    from gymnasium.utils.env_checker import check_env

    check_env(env, skip_render_check=True)
    env.close()
    pixels = make_env(env_id)
    assert "cells" not in pixels.observation_space.spaces
    pixels.close()


def test_env_check_takes_obs_symbolic(capsys):
    assert main(["env-check", MINIGRID, "--obs", "symbolic", "--steps", "50"]) == 0
    assert "symbolic cells" in capsys.readouterr().out


def test_a_family_without_cells_refuses_symbolic_with_a_fix():
    with pytest.raises(EnvError, match="no symbolic observations.*env.obs=pixels"):
        make_env("gym:CartPole-v1", obs="symbolic")
    with pytest.raises(EnvError, match="env.obs must be one of"):
        make_env(MINIGRID, obs="glyphs")


def test_cell_encoder_equals_a_dense_layer_on_the_one_hot_cells():
    torch.manual_seed(0)
    encoder = CellEncoder(cells=25, vocab=31, units=16, layers=2)
    cells = torch.randint(0, 31, (6, 5, 5), dtype=torch.uint8)
    out = encoder(cells)
    assert out.shape == (6, 16) and encoder.out_dim == 16
    onehot = torch.nn.functional.one_hot(cells.reshape(6, 25).long(), 31).float().reshape(6, -1)
    dense = encoder.mlp(onehot)
    torch.testing.assert_close(out, dense, rtol=1e-5, atol=1e-5)
    out.sum().backward()  # the gradient reaches the first layer's rows of the cells seen
    assert encoder.mlp.hidden[0].weight.grad.abs().sum() > 0


def test_cell_decoder_gives_a_categorical_per_cell_whose_loss_falls_when_trained():
    torch.manual_seed(0)
    decoder = CellDecoder(inp=8, cells=25, vocab=31, units=32, layers=1)
    feat = torch.randn(64, 8)
    target = torch.randint(0, 31, (64, 25))
    assert decoder(feat).shape == (64, 25, 31)
    opt = torch.optim.Adam(decoder.parameters(), lr=1e-2)
    losses = []
    for _ in range(60):
        loss = torch.nn.functional.cross_entropy(decoder(feat).flatten(0, 1), target.flatten())
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[0] == pytest.approx(np.log(31), rel=0.1)
    assert losses[-1] < 0.5 * losses[0]


def test_the_conv_cell_net_shares_its_filters_across_cells_and_learns_the_crop():
    # agent.cell_net = conv: the crop as one-hot channels through 3x3 convolutions, in and out.
    torch.manual_seed(0)
    encoder = CellConvEncoder(rows=5, cols=5, vocab=31, depth=8)
    decoder = CellConvDecoder(inp=encoder.out_dim, rows=5, cols=5, vocab=31, depth=8)
    assert encoder.out_dim == 8 * 25 and encoder.net[0].weight.shape == (8, 31, 3, 3)  # one filter bank
    cells = torch.randint(0, 30, (6, 5, 5))
    cells[0, 0, 0] = cells[1, 4, 4] = 30  # id 30 in two crops, in opposite corners
    assert decoder(encoder(cells)).shape == (6, 25, 31)
    encoder(cells).sum().backward()  # both places train id 30's one input channel of the shared filters
    assert encoder.net[0].weight.grad[:, 30].abs().sum() > 0
    grads = []
    for crop in (cells[:1], cells[1:2]):  # each of the two crops alone reaches that same channel
        encoder.zero_grad()
        encoder(crop).sum().backward()
        grads.append(encoder.net[0].weight.grad[:, 30].abs().sum().item())
    assert min(grads) > 0
    opt = torch.optim.Adam([*encoder.parameters(), *decoder.parameters()], lr=1e-2)
    losses = []
    for _ in range(60):
        loss = torch.nn.functional.cross_entropy(decoder(encoder(cells)).flatten(0, 1), cells.flatten())
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[0] == pytest.approx(np.log(31), rel=0.15) and losses[-1] < 0.5 * losses[0]


def _symbolic_agent(overrides=()):
    env = make_env(MINIGRID, obs="symbolic")
    cfg = load_config("debug", [f"env.id={MINIGRID}", "env.obs=symbolic", "behavior.name=p2e",
                                "behavior.task_policy=true", *overrides])
    return Agent(env.observation_space, env.action_space, cfg), env


def _batch(env, B=3, T=8, seed=0):
    rng = np.random.default_rng(seed)
    cells = env.observation_space["cells"]
    actions = rng.integers(env.action_space.n, size=(B, T))
    return {"image": torch.zeros(B, T, 64, 64, 3, dtype=torch.uint8),
            "cells": torch.as_tensor(rng.integers(0, cells.high.max() + 1, (B, T, *cells.shape)), dtype=torch.uint8),
            "vector": torch.as_tensor(rng.integers(0, 2, (B, T, 1)), dtype=torch.float32),
            "action": torch.nn.functional.one_hot(torch.as_tensor(actions), env.action_space.n).float(),
            "reward": torch.zeros(B, T), "is_first": torch.zeros(B, T, dtype=torch.bool),
            "is_terminal": torch.zeros(B, T, dtype=torch.bool)}


@pytest.mark.parametrize("cell_net", ["mlp", "conv"])
def test_a_symbolic_world_model_reads_and_reconstructs_cells_not_pixels(cell_net):
    agent, env = _symbolic_agent([f"agent.cell_net={cell_net}"])
    wm = agent.world_model
    assert wm.obs_key == "cells" and not any(isinstance(m, (ConvEncoder, ConvDecoder)) for m in wm.modules())
    assert isinstance(wm.encoder, CellConvEncoder if cell_net == "conv" else CellEncoder)
    assert isinstance(wm.decoder, CellConvDecoder if cell_net == "conv" else CellDecoder)
    batch = _batch(env)
    _, parts, _ = wm.loss(agent._prepare(batch))
    assert "cells" in parts and "image" not in parts
    # The loss sums a cross-entropy over the 49 cells: near 49 * ln(vocabulary) at initialisation.
    vocab = int(env.observation_space["cells"].high.max()) + 1
    assert parts["cells"].item() == pytest.approx(49 * np.log(vocab), rel=0.15)
    del batch["image"]  # the agent does not need the image of a symbolic env to train or to act
    metrics = agent.train_step(batch)
    assert np.isfinite(metrics["wm/cells"])
    obs, _ = env.reset(seed=0)
    stacked = {k: v[None] for k, v in obs.items() if k != "image"}
    action, _ = agent.act(stacked, np.ones(1, bool), agent.initial_state(1))
    assert action.shape == (1, env.action_space.n)
    decoded = wm.decode(torch.zeros(2, wm.feat_dim))
    assert decoded.shape == (2, 49) and decoded.max() < vocab


def test_imag_last_starts_from_the_last_states_of_each_sequence():
    deter = torch.arange(2 * 5, dtype=torch.float32).view(2, 5, 1)
    stoch = deter.clone()
    terminal = torch.zeros(2, 5, dtype=torch.bool)
    terminal[1, 4] = True
    every = imagination_starts(deter, stoch, terminal)
    assert every["deter"].shape == (10, 1)
    last = imagination_starts(deter, stoch, terminal, last=2)
    assert last["deter"].flatten().tolist() == [3.0, 4.0, 8.0, 9.0]
    assert last["cont"].tolist() == [1.0, 1.0, 1.0, 0.0]
    agent, env = _symbolic_agent(["agent.imag_last=2"])
    seen = []
    original = agent.steps.imagine  # the agent's imagination step (compiled or eager, chosen at build time)
    agent.steps = dataclasses.replace(agent.steps, imagine=lambda actor, start, *a, **k: seen.append(
        len(start["deter"])) or original(actor, start, *a, **k))
    agent.train_step(_batch(env, B=3, T=8))
    assert seen == [6, 6]  # B * imag_last starts, for the exploration and the task policy
    with pytest.raises(ConfigError, match="imag_last"):
        load_config("debug", ["agent.imag_last=40", "agent.batch_length=16"])


def test_the_evidence_preset_is_symbolic_with_fewer_starts_and_smaller_latents():
    cfg = load_config("cpu-evidence")
    assert cfg.env.obs == "symbolic" and cfg.agent.imag_last == 4
    assert (cfg.agent.stoch, cfg.agent.classes) == (16, 16) and cfg.agent.precision == "auto"
    assert (cfg.agent.batch_size, cfg.agent.batch_length, cfg.agent.train_ratio) == (64, 32, 128)
    assert (cfg.agent.actor_lr, cfg.agent.critic_lr, cfg.run.eval_actions) == (1e-4, 1e-4, "sample")
    assert cfg.agent.model_lr == 1e-3 and load_config("cpu-task").agent.model_lr == 1e-4  # DreamerV3 elsewhere
    assert load_config("default").env.obs == "pixels" and load_config("keychest").env.obs == "pixels"


def test_a_symbolic_run_goes_through_every_phase_and_resumes(tmp_path, monkeypatch):
    import imageio.v3 as iio

    from sensei.report.openloop import openloop_from_run
    from sensei.trained import agent_from

    monkeypatch.chdir(tmp_path)
    threads = torch.get_num_threads()
    cfg = sensei.load_config("debug", [f"env.id={MINIGRID}", "env.obs=symbolic", "env.max_steps=40",
                                       "run.prefill=48", "agent.train_ratio=8", "agent.imag_last=4",
                                       "run.progress=false", "agent.threads=1", "run.checkpoint_every=60"])
    try:
        data = sensei.collect("runs/collect", cfg, steps=200)
        labels = sensei.annotate(data.run_dir, annotator="oracle", pairs=120, progress=False)
        reward = sensei.distill(data.run_dir, epochs=2, progress=False)
        chunk = np.load(next((tmp_path / "runs" / "collect" / "replay").rglob("*.npz")))
        assert chunk["cells"].dtype == np.uint8 and chunk["cells"].shape[1:] == (7, 7)
        assert any(k.startswith("frames/") for k in chunk.files)  # R_psi and the oracle still see frames
        explore_dir = tmp_path / "runs" / "sensei"
        first = sensei.explore(explore_dir, cfg, motif=reward.out_dir, steps=90)  # stopped at 90 ...
        resumed = sensei.explore(explore_dir, cfg, motif=reward.out_dir, steps=150)  # ... and resumed to 150
        task = sensei.finetune(resumed.run_dir, steps=60)
    finally:
        torch.set_num_threads(threads)
    assert labels.done == 120 and first.env_steps == 90 and resumed.env_steps == 150 and task.env_steps == 60
    metrics = [json.loads(line) for line in (explore_dir / "metrics.jsonl").read_text().splitlines()]
    assert metrics[-1]["env_steps"] == 150 and "train/wm/cells" in metrics[-1]
    assert "train/wm/image" not in metrics[-1] and "train/wm/r_sem" in metrics[-1]

    agent = agent_from(explore_dir).agent
    result = openloop_from_run(agent, explore_dir, count=2)
    assert result.truth.shape == result.prediction.shape and result.truth.shape[2:] == (64, 64, 3)
    assert result.truth.std() > 0 and result.prediction.std() > 0

    assert main(["report", str(explore_dir), "--out", str(tmp_path / "report"), "--sequences", "2"]) == 0
    text = (tmp_path / "report" / "report.md").read_text()
    assert "(coverage.png)" in text and "(openloop-sensei/openloop.png)" in text
    assert "cells drawn as tiles" in text
    assert main(["eval", str(task.run_dir), "--episodes", "1", "--video", "--out", str(tmp_path / "eval")]) == 0
    summary = json.loads((tmp_path / "eval" / "eval.json").read_text())
    frames = iio.imread(tmp_path / "eval" / summary["episodes"][0]["video"], index=None)
    assert frames.shape[0] == summary["episodes"][0]["length"] + 1 and frames.std() > 0


def test_a_symbolic_policy_predicts_from_the_envs_observation(tmp_path):
    cfg = load_config("debug", [f"env.id={MINIGRID}", "env.obs=symbolic", "env.max_steps=30", "run.prefill=40",
                                "agent.train_ratio=8", "run.progress=false", "agent.threads=1",
                                "behavior.name=dreamer"])
    threads = torch.get_num_threads()
    try:
        sensei.train(tmp_path / "run", cfg, steps=60)
        policy = sensei.load_policy(tmp_path / "run")
        env = policy.make_env()
        assert isinstance(env.observation_space, gym.spaces.Dict) and "cells" in env.observation_space.spaces
        obs, _ = env.reset(seed=0)
        action, state = policy.predict(obs)
        assert env.action_space.contains(int(action))
        env.close()
    finally:
        torch.set_num_threads(threads)
