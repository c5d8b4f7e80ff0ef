"""agent.precision=auto: bf16 only where the CPU multiplies it natively (the measurement is mocked)."""

from __future__ import annotations

import json

import pytest
import torch

from sensei.agent import precision
from sensei.config import load_config


@pytest.fixture
def measured(monkeypatch, tmp_path):
    """Set the measured bf16 speedup (fp32 time / bf16 time) and count how often it is measured."""
    monkeypatch.setenv("SENSEI_CACHE_DIR", str(tmp_path / "cache"))
    calls = []

    def set_speedup(value: float):
        def fake(*args, **kwargs):
            calls.append(value)
            return value
        monkeypatch.setattr(precision, "measure_cpu_speedup", fake)
        return calls
    return set_speedup


def test_auto_is_fp32_where_bf16_is_slower(measured):
    measured(0.012)  # an AMD EPYC without AMX: bf16 matmul ~80x slower
    choice = precision.choose_precision("auto", torch.device("cpu"))
    assert choice.precision == "fp32" and "0.012x" in choice.reason and "auto" in choice.reason


def test_auto_is_bf16_where_bf16_is_faster(measured):
    measured(6.5)  # a Xeon with AMX
    assert precision.choose_precision("auto", torch.device("cpu")).precision == "bf16"


def test_the_measurement_is_cached_per_machine(measured, tmp_path):
    calls = measured(0.5)
    for _ in range(3):
        precision.choose_precision("auto", torch.device("cpu"))
    assert len(calls) == 1
    cache = json.loads((tmp_path / "cache" / "precision.json").read_text())
    entry = next(iter(cache.values()))
    assert entry["speedup"] == 0.5 and entry["cpu"] == precision.cpu_model()


def test_explicit_bf16_on_a_slow_cpu_runs_but_warns_once(measured, capsys):
    measured(0.01)
    precision._warned.clear()
    for _ in range(2):
        assert precision.choose_precision("bf16", torch.device("cpu")).precision == "bf16"
    err = capsys.readouterr().err
    assert err.count("without native bf16") == 1 and "0.01x" in err and "agent.precision=auto" in err


def test_fp32_never_measures(measured):
    calls = measured(3.0)
    assert precision.choose_precision("fp32", torch.device("cpu")).precision == "fp32" and not calls


def test_cpu_presets_say_auto_and_the_agent_records_its_choice(measured):
    import gymnasium as gym
    import numpy as np

    from sensei.agent import Agent

    assert load_config("cpu").agent.precision == load_config("cpu-task").agent.precision == "auto"
    measured(0.02)
    cfg = load_config(["debug"], ["agent.precision=auto", "agent.device=cpu"])
    obs_space = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)})
    agent = Agent(obs_space, gym.spaces.Discrete(3), cfg)
    assert agent.precision.precision == "fp32"
    with agent._autocast():
        assert not torch.is_autocast_enabled("cpu")


def test_a_run_records_precision_in_run_json_and_config(measured, tmp_path):
    pytest.importorskip("minigrid")
    from sensei.run import TrainingRun

    measured(0.02)
    cfg = load_config("debug", ["env.id=minigrid:DoorKey-5x5", "env.max_steps=20", "run.steps=80", "run.prefill=64",
                                "agent.precision=auto", "run.progress=false", "agent.device=cpu"])
    TrainingRun(cfg, tmp_path / "run").run()
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert info["precision"]["chosen"] == "fp32" and "0.02x" in info["precision"]["reason"]
    assert "# this start: agent.precision=auto: fp32" in (tmp_path / "run" / "config.yaml").read_text()


def test_a_run_started_in_bf16_resumes_with_auto(measured, tmp_path):
    """A run moved to a machine without bf16 resumes under auto (precision is not part of the run's state)."""
    pytest.importorskip("minigrid")
    from sensei.run import TrainingRun

    measured(0.02)
    base = ["env.id=minigrid:DoorKey-5x5", "env.max_steps=20", "run.prefill=64", "run.progress=false",
            "agent.device=cpu"]
    TrainingRun(load_config("debug", base + ["run.steps=70", "agent.precision=bf16"]), tmp_path / "run").run()
    cfg = load_config("debug", base + ["run.steps=90", "agent.precision=auto"])
    counters = TrainingRun(cfg, tmp_path / "run").run()
    assert counters["env_steps"] >= 90


def test_the_precision_notice_is_one_short_line_and_the_variant_the_next(measured, tmp_path, capsys):
    pytest.importorskip("minigrid")
    from sensei.run import TrainingRun

    measured(2.4)
    cfg = load_config("debug", ["env.id=minigrid:DoorKey-5x5", "env.max_steps=20", "run.steps=70", "run.prefill=64",
                                "agent.precision=auto", "run.progress=false", "agent.device=cpu",
                                "behavior.name=sensei"])
    TrainingRun(cfg, tmp_path / "run", scorer=lambda frames, vector: frames.mean(axis=(1, 2, 3)) / 255.0).run()
    lines = [line for line in capsys.readouterr().out.splitlines() if line.strip()]
    assert lines[0].startswith("agent.precision=auto: bf16 (") and "; agent.compile=false" in lines[0]
    assert len(lines[0]) <= 100, lines[0]  # it was ~230 characters with the variant, 3-4 terminal lines
    assert lines[1].startswith("behavior.variant=offset_free: ")
