"""Downstream finetuning: a DreamerV3 task policy starts from an explored world model and its replay."""

import json

import pytest
import torch

pytest.importorskip("minigrid")

from sensei.cli import main  # noqa: E402
from sensei.config import load_config, read_config  # noqa: E402
from sensei.errors import SenseiError  # noqa: E402
from sensei.run import TrainingRun
from sensei.rundir import RunFolder  # noqa: E402
from sensei.trained import world_model_into as load_world_model  # noqa: E402
from sensei.utils import read_jsonl  # noqa: E402


@pytest.fixture(scope="module")
def explored(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("explored")
    cfg = load_config("debug", ["env.id=minigrid:DoorKey-5x5", "env.max_steps=40", "run.steps=160",
                                "run.prefill=64", "agent.train_ratio=16", "run.progress=false",
                                "behavior.name=p2e"])
    TrainingRun(cfg, run_dir).run()
    return run_dir


def test_finetune_starts_from_the_explored_world_model_and_replay(explored, capsys):
    assert main(["finetune", str(explored), "--steps", "64", "--set", "run.progress=false"]) == 0
    out = explored / "finetune-reward"
    cfg = read_config(out / "config.yaml")
    assert cfg.behavior.name == "dreamer" and cfg.run.prefill == 0 and cfg.agent.deter == 64
    info = json.loads((out / "run.json").read_text())
    assert info["kind"] == "finetune" and info["init_from"] == str(explored.resolve())
    counters = RunFolder(out).counters()
    assert counters["env_steps"] == 64
    # No random prefill: updates start at once because the explored replay is sampled too.
    assert counters["updates"] == 64 * 16 // (4 * 16)
    assert read_jsonl(out / "metrics.jsonl")[-1]["replay_steps"] > 160
    assert "finetuned reward for 64 steps" in capsys.readouterr().out


def test_load_world_model_copies_weights_and_skips_missing_heads(explored):
    from sensei.agent import Agent
    from sensei.envs.base import make_env

    env = make_env("minigrid:DoorKey-5x5")
    cfg = load_config("debug", ["behavior.name=dreamer"])
    agent = Agent(env.observation_space, env.action_space, cfg)
    source = torch.load(explored / "checkpoints" / "latest.pt", weights_only=False)["agent"]["nets"]
    key = next(k for k in source if k.startswith("world_model.") and source[k].dtype.is_floating_point)
    before = agent.world_model.state_dict()[key[len("world_model."):]].clone()
    load_world_model(agent, explored)
    after = agent.world_model.state_dict()[key[len("world_model."):]]
    assert torch.equal(after, source[key]) and not torch.equal(before, after)

    bigger = Agent(env.observation_space, env.action_space, load_config("debug", ["agent.deter=32"]))
    with pytest.raises(SenseiError, match="other sizes"):
        load_world_model(bigger, explored)
    with pytest.raises(SenseiError, match="no checkpoint"):
        load_world_model(agent, explored / "nowhere")


def test_finetune_scratch_baseline_and_bad_folder(explored, tmp_path, capsys):
    assert main(["finetune", str(explored), "--steps", "40", "--scratch", "--set", "run.progress=false",
                 "--set", "run.prefill=32", "--out", str(tmp_path / "scratch")]) == 0
    info = json.loads((tmp_path / "scratch" / "run.json").read_text())
    assert info["init_from"] is None and info["replay_sources"] == []
    assert read_jsonl(tmp_path / "scratch" / "metrics.jsonl")[-1]["replay_steps"] < 60
    assert main(["finetune", str(tmp_path / "missing"), "--steps", "10"]) == 2
    assert "is not a run folder" in capsys.readouterr().err
