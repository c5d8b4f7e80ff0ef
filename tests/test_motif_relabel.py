"""``sensei relabel``: r_sem written into every chunk, resumable, redone for another model."""

import argparse

import numpy as np
import pytest
import torch

import sensei.motif.relabel as relabel_module
from sensei.cli.motif import register
from sensei.data.chunks import list_chunks, load_chunk
from sensei.data.reader import chunk_names, read_chunk
from sensei.motif import RewardNet, load_reward_model, save_reward_model
from sensei.motif.model import Architecture
from sensei.motif.relabel import model_inputs, read_manifest, relabel
from test_motif_helpers import write_synthetic_replay


def _model(folder, seed, vector_dim=1):
    torch.manual_seed(seed)
    net = RewardNet(Architecture(input_size=(24, 24), channels_max=8, vector_dim=vector_dim))
    save_reward_model(folder, net, {"train_view": "main", "reward_stats": {"mean": 0.5, "std": 2.0}})
    return load_reward_model(folder)


@pytest.fixture
def run_dir(tmp_path):
    write_synthetic_replay(tmp_path / "run", chunks=4, steps=10, size=24, frame_every=2)
    return tmp_path / "run"


def test_interrupted_relabel_resumes_and_does_every_chunk_exactly_once(run_dir, tmp_path, monkeypatch):
    model = _model(tmp_path / "m1", seed=0)
    saved = []
    real_save = relabel_module.add_step_key

    def failing_save(run, name, key, values):
        if len(saved) == 2:
            raise KeyboardInterrupt  # a Ctrl-C after two chunks
        saved.append(name)
        real_save(run, name, key, values)

    monkeypatch.setattr(relabel_module, "add_step_key", failing_save)
    with pytest.raises(KeyboardInterrupt):
        relabel(run_dir, model, progress=False)
    monkeypatch.setattr(relabel_module, "add_step_key", lambda r, n, k, v: (saved.append(n), real_save(r, n, k, v)))
    report = relabel(run_dir, model, progress=False)
    assert (report.relabelled, report.already_done, report.remaining) == (2, 2, 0)
    assert sorted(saved) == chunk_names(run_dir)  # each chunk written once
    for name in chunk_names(run_dir):
        chunk = read_chunk(run_dir, name, views=("main",))
        frames, vectors, _ = model_inputs(chunk, model)
        np.testing.assert_allclose(chunk.values["r_sem"], model.score(frames, vectors), rtol=1e-5)
        assert chunk.values["r_sem"].dtype == np.float32
        assert chunk.values["r_sem"].shape == chunk.values["reward"].shape
    assert relabel(run_dir, model, progress=False).relabelled == 0


def test_limit_stops_early_and_another_model_redoes_every_chunk(run_dir, tmp_path):
    first = _model(tmp_path / "m1", seed=0)
    report = relabel(run_dir, first, limit=1, progress=False)
    assert (report.relabelled, report.remaining) == (1, 3)
    assert relabel(run_dir, first, progress=False).relabelled == 3
    before = load_chunk(list_chunks(run_dir)[0])["r_sem"]
    second = _model(tmp_path / "m2", seed=1)
    assert relabel(run_dir, second, progress=False).relabelled == 4
    assert not np.allclose(load_chunk(list_chunks(run_dir)[0])["r_sem"], before)
    manifest = read_manifest(run_dir)
    assert {entry["model"] for entry in manifest["chunks"].values()} == {f"{second.fingerprint}:normalized"}
    assert relabel(run_dir, second, normalize=False, progress=False).relabelled == 4  # raw values differ


def test_steps_without_a_kept_frame_are_scored_from_the_agent_image(run_dir, tmp_path):
    model = _model(tmp_path / "m1", seed=0)
    chunk = load_chunk(list_chunks(run_dir)[0])
    frames, _, from_frames = model_inputs(read_chunk(run_dir, chunk_names(run_dir)[0], views=("main",)), model)
    assert from_frames == 5 and frames.shape == (10, 24, 24, 3)
    np.testing.assert_array_equal(frames[0], chunk["frames/main"][0])
    report = relabel(run_dir, model, progress=False)
    assert (report.from_frames, report.from_image) == (20, 20)


def test_relabel_command(run_dir, tmp_path, capsys):
    _model(tmp_path / "m1", seed=0)
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(["relabel", str(run_dir), "--motif", str(tmp_path / "m1"), "--no-progress"])
    assert args.func(args) == 0
    assert "relabelled 4 chunks" in capsys.readouterr().out
    assert all("r_sem" in load_chunk(p) for p in list_chunks(run_dir))



def test_relabel_writes_the_runs_r_psi_scale_raw_and_clipped(run_dir, tmp_path):
    """An `authors` run stores raw R_psi clipped to +-motif.clip; relabelling writes that scale, and a
    change of scale relabels every chunk again."""
    model = _model(tmp_path / "m1", seed=0)
    first = chunk_names(run_dir)[0]
    frames, vectors, _ = model_inputs(read_chunk(run_dir, first, views=("main",)), model)
    raw = model.score(frames, vectors, normalize=False)
    clip = float(np.median(np.abs(raw)))  # half the steps are clipped
    relabel(run_dir, model, normalize=False, clip=clip, progress=False)
    stored = read_chunk(run_dir, first).values["r_sem"]
    np.testing.assert_allclose(stored, np.clip(raw, -clip, clip), rtol=1e-5)
    assert np.isclose(np.abs(stored).max(), clip) and not np.allclose(stored, raw)
    assert relabel(run_dir, model, normalize=False, clip=clip, progress=False).relabelled == 0
    assert relabel(run_dir, model, normalize=False, progress=False).relabelled == len(chunk_names(run_dir))
    np.testing.assert_allclose(read_chunk(run_dir, first).values["r_sem"], raw, rtol=1e-5)
