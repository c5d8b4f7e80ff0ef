"""The paper's Robodesk and Pokemon presets run end to end at debug sizes (a stand-in R_psi)."""

import warnings

import numpy as np
import pytest

from sensei.config import load_config
from sensei.data import chunks
from sensei.run import TrainingRun
from sensei.utils import read_jsonl

# Two world-model updates after the random prefill: enough to run every stage of the loop.
RUN = ["run.steps=64", "run.prefill=32", "run.log_every=16", "run.checkpoint_every=64", "run.progress=false",
       "agent.train_ratio=4"]


def brightness(frames, vector):
    """A stand-in R_psi: the mean brightness of the frame."""
    return frames.reshape(len(frames), -1).mean(1) / 255.0


def _run(cfg, run_dir, view):
    trainer = TrainingRun(cfg, run_dir, scorer=brightness)
    trainer.scorer.view = view  # the frame a trained R_psi names as its train_view
    return trainer.run()


def _episodes_and_steps(run_dir):
    loaded = [chunks.load_chunk(path) for path in chunks.list_chunks(run_dir)]
    steps = sum(len(chunk["is_first"]) for chunk in loaded)
    return loaded, steps


@pytest.mark.slow
def test_robodesk_preset_end_to_end(tmp_path):
    pytest.importorskip("robodesk")
    cfg = load_config(["robodesk-gpt4-2cam", "debug"], [*RUN, "env.max_steps=30"])
    assert cfg.env.id == "robodesk:desk" and cfg.behavior.name == "sensei" and cfg.behavior.quantile == 0.75
    counters = _run(cfg, tmp_path, "right")
    assert counters["env_steps"] >= 64
    loaded, steps = _episodes_and_steps(tmp_path)
    chunk = loaded[0]
    assert chunk["state"].shape[1:] == (73,) and chunk["frames/left"].shape[1:] == (224, 224, 3)
    assert "interaction/drawer" in chunk and "task_reward/open_drawer_light" in chunk
    assert np.isfinite(chunk["r_sem"]).all()
    assert any("train/wm/r_sem" in r for r in read_jsonl(tmp_path / "metrics.jsonl"))


@pytest.mark.slow
def test_pokemon_preset_end_to_end_on_the_test_rom(tmp_path):
    pytest.importorskip("pyboy")
    from gb_test_rom import build_rom

    rom = tmp_path / "test.gb"
    rom.write_bytes(build_rom())
    cfg = load_config(["pokemon", "debug"], [*RUN, f"env.kwargs.rom={rom}", "env.kwargs.length_schedule=[[0, 20]]"])
    assert cfg.env.id == "pokemon:red" and cfg.behavior.chi == 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the test ROM is not Pokemon Red, and has no start state
        counters = _run(cfg, tmp_path / "run", "main")
    assert counters["env_steps"] >= 64
    loaded, steps = _episodes_and_steps(tmp_path / "run")
    assert sum(int(chunk["is_first"].sum()) for chunk in loaded) >= 3  # 20-step episodes from the schedule
    assert "task_reward/tiles" in loaded[0] and "oracle/max_segment" in loaded[0]
