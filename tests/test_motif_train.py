"""Training R_psi: learns oracle preferences, keeps the best epoch, resumes after kill -9, grid search."""

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from sensei.cli.motif import register
from sensei.config import DistillConfig, load_config
from sensei.errors import ConfigError, SenseiError
from sensei.motif import load_reward_model
from sensei.motif.data import apply_split, load_preferences, load_split
from sensei.motif.train import evaluate, train_reward_model
from sensei.utils import read_jsonl
from test_motif_helpers import oracle_pairs, write_label_store, write_synthetic_replay

FAST = DistillConfig(epochs=10, lr=2e-3, channels_max=16, batch_size=32, val_fraction=0.2)


@pytest.fixture(scope="module")
def labelled_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("run")
    refs = write_synthetic_replay(run_dir, chunks=2, steps=60, size=24)
    db = write_label_store(run_dir / "annotations" / "oracle" / "labels.sqlite", run_dir,
                           oracle_pairs(refs, 240))
    return run_dir, db


def _distill_cli(argv):
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(argv)
    return args.func(args)


def test_training_learns_oracle_preferences_and_keeps_the_best_epoch(labelled_run, tmp_path):
    run_dir, db = labelled_run
    data = load_preferences([db])
    result = train_reward_model(data, tmp_path, FAST, progress=False)
    history = read_jsonl(tmp_path / "metrics.jsonl")
    assert [r["epoch"] for r in history] == list(range(FAST.epochs))
    assert result.val_accuracy >= 0.85
    val_losses = [r["val_loss"] for r in history]
    assert result.best_epoch == int(np.argmin(val_losses))
    model = load_reward_model(tmp_path)
    meta = model.metadata
    assert meta["epoch"] == result.best_epoch and meta["val"]["loss"] == pytest.approx(min(val_losses))
    assert meta["label_source"]["count"] == len(data) and meta["train_view"] == "main"
    assert meta["training"]["lr"] == FAST.lr and meta["architecture"]["vector_dim"] == 1
    assert meta["reward_stats"]["std"] > 0 and "0.9" in meta["reward_stats"]["quantiles"]
    _, val, _ = apply_split(data, load_split(tmp_path))
    assert evaluate(model.net, val)["loss"] == pytest.approx(meta["val"]["loss"], abs=1e-5)
    # Normalised over the training images: mean ~0, std ~1.
    train, _, _ = apply_split(data, load_split(tmp_path))
    steps = train.used_steps()
    r_sem = model.score(train.frames[steps], train.vectors[steps])
    assert abs(r_sem.mean()) < 1e-3 and r_sem.std() == pytest.approx(1.0, abs=1e-3)


_TRAIN_SCRIPT = """
import sys, torch
torch.set_num_threads(1)
from sensei.motif.data import load_preferences
from sensei.config import DistillConfig
from sensei.motif.train import train_reward_model
cfg = DistillConfig(epochs={epochs}, lr=1e-3, channels_max=16, val_fraction=0.2)
train_reward_model(load_preferences([sys.argv[1]]), sys.argv[2], cfg, progress=False)
"""


def test_kill_9_during_training_resumes_and_keeps_the_best_checkpoint(labelled_run, tmp_path):
    run_dir, db = labelled_run
    epochs = 16
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-c", _TRAIN_SCRIPT.format(epochs=epochs), str(db), str(out)])
    deadline = time.time() + 120
    while time.time() < deadline and len(read_jsonl(out / "metrics.jsonl")) < 3 and proc.poll() is None:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = len(read_jsonl(out / "metrics.jsonl"))
    assert 3 <= done_before < epochs, "the kill came too late to test a resume"

    data = load_preferences([db])
    cfg = DistillConfig(epochs=epochs, lr=1e-3, channels_max=16, val_fraction=0.2)
    # One thread here as in the killed process: another thread count sums in another order, and
    # training amplifies that to percents within ten epochs (this test then depended on whether an
    # earlier test in the same process had changed torch's thread count).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        resumed = train_reward_model(data, out, cfg, progress=False)
        uninterrupted = train_reward_model(data, tmp_path / "straight", cfg, progress=False)
    finally:
        torch.set_num_threads(threads)
    history = read_jsonl(out / "metrics.jsonl")
    assert [r["epoch"] for r in history] == list(range(epochs))  # every epoch exactly once
    np.testing.assert_allclose([r["val_loss"] for r in history],
                               [r["val_loss"] for r in uninterrupted.history], rtol=1e-4)
    model = load_reward_model(out)
    assert model.metadata["epoch"] == int(np.argmin([r["val_loss"] for r in history])) == resumed.best_epoch
    _, val, _ = apply_split(data, load_split(out))
    assert evaluate(model.net, val)["loss"] == pytest.approx(resumed.val_loss, abs=1e-5)


def test_a_checkpoint_torn_between_weights_and_metadata_is_repaired_on_resume(labelled_run, tmp_path):
    run_dir, db = labelled_run
    data = load_preferences([db])
    result = train_reward_model(data, tmp_path, FAST, progress=False)
    net = load_reward_model(tmp_path).net
    with torch.no_grad():
        for p in net.parameters():
            p.add_(1.0)
    from safetensors.torch import save_file

    save_file({k: v.contiguous() for k, v in net.state_dict().items()}, tmp_path / "model.safetensors")
    with pytest.raises(SenseiError):
        load_reward_model(tmp_path)
    again = train_reward_model(data, tmp_path, FAST, progress=False)
    assert again.best_epoch == result.best_epoch and len(again.history) == FAST.epochs
    _, val, _ = apply_split(data, load_split(tmp_path))
    assert evaluate(load_reward_model(tmp_path).net, val)["loss"] == pytest.approx(result.val_loss, abs=1e-5)


def test_resuming_with_other_settings_is_refused(labelled_run, tmp_path):
    _, db = labelled_run
    data = load_preferences([db])
    train_reward_model(data, tmp_path, DistillConfig(epochs=1, channels_max=8, val_fraction=0.2), progress=False)
    with pytest.raises(SenseiError, match="other settings"):
        train_reward_model(data, tmp_path, DistillConfig(epochs=1, channels_max=8, val_fraction=0.2, lr=0.5),
                           progress=False)


def test_distill_settings_are_config_keys_with_lists():
    cfg = load_config("default", ["distill.lr=3e-5", "distill.batch_size=64", "distill.grid_lr=[1e-4, 1e-5]"]).distill
    assert (cfg.lr, cfg.batch_size, cfg.grid_lr) == (3e-5, 64, (1e-4, 1e-5))
    with pytest.raises(ConfigError, match="unknown config key 'distill.learning_rate'"):
        load_config("default", ["distill.learning_rate=1"])
    with pytest.raises(ConfigError, match="distill.epochs"):
        load_config("default", ["distill.epochs=many"])


def test_distill_command_writes_a_loadable_checkpoint_into_run_dir_motif(labelled_run):
    run_dir, _ = labelled_run
    assert _distill_cli(["distill", str(run_dir), "--epochs", "2", "--set", "distill.channels_max=8",
                         "--no-progress"]) == 0
    model = load_reward_model(Path(run_dir) / "motif")
    assert model.metadata["training"]["epochs"] == 2 and (Path(run_dir) / "motif" / "split.json").exists()


def test_grid_search_tries_every_combination_and_promotes_the_best(labelled_run, tmp_path):
    run_dir, db = labelled_run
    out = tmp_path / "grid"
    assert _distill_cli(["distill", str(run_dir), "--labels", str(db), "--out", str(out), "--grid",
                         "--epochs", "2", "--no-progress", "--set", "distill.grid_lr=[1e-3,1e-6]",
                         "--set", "distill.grid_batch_size=[32]", "--set", "distill.grid_weight_decay=[0,1e-4]",
                         "--set", "distill.grid_channels_max=[8]"]) == 0
    table = (out / "grid_results.csv").read_text().splitlines()
    assert len(table) == 1 + 4
    trial_losses = {}
    for trial in (out / "grid").iterdir():
        trial_losses[trial.name] = json.loads((trial / "metadata.json").read_text())["val"]["loss"]
    winner = min(trial_losses, key=trial_losses.get)
    model = load_reward_model(out)
    assert model.metadata["grid"]["winner"] == winner
    assert model.metadata["val"]["loss"] == pytest.approx(trial_losses[winner])
    assert table[1].startswith(winner + ",")
    assert (out / "grid_results.md").read_text().count("\n") == 6
