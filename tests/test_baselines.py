"""The SB3 baselines (ppo, rnd): they learn an easy task, write a normal run folder, and resume after kill -9."""

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("minigrid")
pytest.importorskip("stable_baselines3")

from kill_helpers import SUBPROCESS_ENV, kill_when_checkpointed  # noqa: E402
from sensei.baselines import train_baseline  # noqa: E402
from sensei.baselines.sb3 import SB3Env  # noqa: E402
from sensei.config import load_config  # noqa: E402
from sensei.envs.base import make_env  # noqa: E402
from sensei.errors import ConfigError  # noqa: E402
from sensei.report.plots import interaction_totals, plot_curves  # noqa: E402
from sensei.utils import read_jsonl  # noqa: E402

ENV = "minigrid:Empty-5x5"
# Test-sized PPO: 8 envs x 32 steps per rollout, a short horizon, small annotation frames.
FAST = ["env.num_envs=8", "env.max_steps=40", "env.kwargs.tile_size=8", "baseline.n_steps=32",
        "baseline.batch_size=128", "baseline.learning_rate=1e-3", "baseline.gamma=0.95",
        "run.progress=false", "run.log_every=500", "agent.threads=1"]


@pytest.fixture(autouse=True)
def _restore_torch_threads():
    """agent.threads=1 (small nets: two threads only contend) must not leak into later tests."""
    import torch

    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def _cfg(method, steps, *extra):
    return load_config("default", [f"env.id={ENV}", f"behavior.name={method}", f"run.steps={steps}", *FAST, *extra])


def _random_policy_returns(episodes=40):
    env = SB3Env(make_env(ENV, max_steps=40, tile_size=8), seed=123)
    rng = np.random.default_rng(0)
    returns, goals = [], []
    for _ in range(episodes):
        env.reset()
        done = False
        while not done:
            _, _, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
            done = terminated or truncated
        returns.append(info["sensei_episode"]["return"])
        goals.append(info["sensei_episode"]["interactions/goal_reached"])
    return float(np.mean(returns)), float(np.mean(goals))


def _late_episodes(run_dir, after):
    return [r for r in read_jsonl(run_dir / "episodes.jsonl") if r["env_steps"] > after]


def test_ppo_learns_empty_room_above_random(tmp_path):
    counters = train_baseline(_cfg("ppo", 4000), tmp_path)
    assert counters["env_steps"] == 4000 and counters["updates"] > 0
    late = _late_episodes(tmp_path, 3000)
    random_return, random_goals = _random_policy_returns()
    ppo_return = np.mean([r["return"] for r in late])
    assert len(late) >= 20
    assert ppo_return > random_return + 0.25, (ppo_return, random_return)
    assert np.mean([r["interactions/goal_reached"] for r in late]) > random_goals + 0.3


def test_rnd_predictor_learns_and_the_mixed_reward_beats_random(tmp_path):
    cfg = _cfg("rnd", 4000, "baseline.rnd_ext_coef=1.0", "baseline.rnd_int_coef=0.1")
    train_baseline(cfg, tmp_path)
    losses = [r["train/rnd/loss"] for r in read_jsonl(tmp_path / "metrics.jsonl") if "train/rnd/loss" in r]
    assert len(losses) >= 4 and losses[-1] < losses[0] / 3
    late = _late_episodes(tmp_path, 3000)
    assert all(np.isfinite(r["r_int"]) and r["r_int"] > 0 for r in late)
    random_return, _ = _random_policy_returns()
    rnd_return = np.mean([r["return"] for r in late])
    assert rnd_return > random_return + 0.2, (rnd_return, random_return)


def test_run_folder_matches_the_dreamer_runs_and_the_report_reads_it(tmp_path):
    train_baseline(_cfg("ppo", 512, "baseline.use_vector=false", "run.log_every=128"), tmp_path)
    assert {"config.yaml", "run.json", "metrics.jsonl", "episodes.jsonl", "checkpoints", "tb"} <= {
        p.name for p in tmp_path.iterdir()}
    episodes = read_jsonl(tmp_path / "episodes.jsonl")
    interaction_keys = {f"interactions/{n}" for n in make_env(ENV).interaction_names}
    assert episodes and all({"env_steps", "episode", "length", "return", "terminated"} | interaction_keys
                            <= set(r) for r in episodes)
    assert [r["env_steps"] for r in episodes] == sorted(r["env_steps"] for r in episodes)
    metrics = read_jsonl(tmp_path / "metrics.jsonl")
    assert [r["env_steps"] for r in metrics] == [128, 256, 384, 512]
    assert metrics[-1]["interactions_total/goal_reached"] == interaction_totals(tmp_path)["goal_reached"]
    assert "train/value_loss" in metrics[-1]
    assert plot_curves({"ppo": [tmp_path]}, tmp_path / "curves.png").stat().st_size > 0
    assert train_baseline(_cfg("ppo", 512, "baseline.use_vector=false", "run.log_every=128"),
                          tmp_path)["env_steps"] == 512  # finished: nothing more to do
    assert len(read_jsonl(tmp_path / "episodes.jsonl")) == len(episodes)


def test_adapter_drops_the_vector_and_checks_the_task_name():
    env = SB3Env(make_env(ENV), use_vector=False)
    assert set(env.observation_space.spaces) == {"image"}
    obs, _ = env.reset()
    assert set(obs) == {"image"} and obs["image"].shape == (64, 64, 3)
    with pytest.raises(ConfigError, match="run.task=reward"):
        SB3Env(make_env(ENV), task="open_chest")


def test_batch_larger_than_a_rollout_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="baseline.batch_size"):
        train_baseline(_cfg("ppo", 100, "baseline.batch_size=512"), tmp_path)


def _cmd(run_dir, steps):
    return [sys.executable, "-m", "sensei.cli", "train", "--behavior", "rnd", "--env", ENV, "--steps", str(steps),
            "--run-dir", str(run_dir), "--set", "run.checkpoint_every=64",
            *[arg for item in FAST for arg in ("--set", item)], "--set", "env.num_envs=2",
            "--set", "baseline.n_steps=32", "--set", "baseline.batch_size=32"]


def test_kill_9_then_rerun_continues_to_the_same_total(tmp_path):
    run_dir = tmp_path / "run"
    at_kill = kill_when_checkpointed(_cmd(run_dir, 1024), run_dir, lambda c: c["env_steps"] >= 192)
    assert 192 <= at_kill["env_steps"] < 1024
    out = subprocess.run(_cmd(run_dir, 1024), env=SUBPROCESS_ENV, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stdout + out.stderr
    assert f"resumed {run_dir} at step {at_kill['env_steps']}" in out.stdout
    assert "done: 1024 env steps" in out.stdout
    steps = [r["env_steps"] for r in read_jsonl(run_dir / "episodes.jsonl")]
    assert steps == sorted(steps) and steps[-1] <= 1024
    assert [r["episode"] for r in read_jsonl(run_dir / "episodes.jsonl")] == list(range(1, len(steps) + 1))
    metric_steps = [r["env_steps"] for r in read_jsonl(run_dir / "metrics.jsonl") if "fps" in r]
    assert metric_steps == sorted(set(metric_steps)) and metric_steps[-1] == 1024
