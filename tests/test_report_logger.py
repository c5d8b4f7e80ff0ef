"""Weights & Biases as a logger (offline): run files hold the metrics and the config; a resume continues the run."""

import json
import struct

import pytest
import torch

pytest.importorskip("minigrid")
pytest.importorskip("wandb")

from sensei.config import load_config  # noqa: E402
from sensei.run import TrainingRun  # noqa: E402

BLOCK = 32768  # W&B's transaction log: LevelDB-style 32 KiB blocks of (crc, length, type) records


def _records(path):
    """Every protobuf Record of a ``run-<id>.wandb`` file."""
    from wandb.proto import wandb_internal_pb2 as pb

    data, pos, buf = path.read_bytes(), 7, b""
    while pos + 7 <= len(data):
        if BLOCK - pos % BLOCK < 7:
            pos += BLOCK - pos % BLOCK
            continue
        _, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        buf += data[pos + 7:pos + 7 + length]
        pos += 7 + length
        if kind in (1, 4):  # a full record, or the last piece of one
            record = pb.Record()
            record.ParseFromString(buf)
            buf = b""
            yield record


def _history(path):
    rows = []
    for record in _records(path):
        if record.WhichOneof("record_type") == "history":
            rows.append({item.key or "/".join(item.nested_key): json.loads(item.value_json)
                         for item in record.history.item})
    return rows


def test_wandb_offline_run_holds_the_metrics_and_resumes_the_same_run(tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    overrides = ["env.id=minigrid:DoorKey-5x5", "env.max_steps=30", "behavior.name=random", "run.progress=false",
                 "run.prefill=64", "agent.train_ratio=8", "run.log_every=40", "run.checkpoint_every=40",
                 "run.logger=both", "agent.threads=1"]
    threads = torch.get_num_threads()
    try:
        TrainingRun(load_config("debug", overrides + ["run.steps=100"]), tmp_path).run()
        run_id = json.loads((tmp_path / "wandb.json").read_text())["id"]
        TrainingRun(load_config("debug", overrides + ["run.steps=160"]), tmp_path).run()
    finally:
        torch.set_num_threads(threads)
    assert json.loads((tmp_path / "wandb.json").read_text())["id"] == run_id

    files = sorted((tmp_path / "wandb").glob("offline-run-*/run-*.wandb"))
    assert len(files) == 2 and all(f.name == f"run-{run_id}.wandb" for f in files)
    first, resumed = _history(files[0]), _history(files[1])
    assert [r["env_steps"] for r in first if "fps" in r] == [40, 80, 100]
    assert [r["env_steps"] for r in resumed if "fps" in r] == [140, 160]
    assert all("train/wm/loss" in r for r in first + resumed if "fps" in r and r["env_steps"] > 64)
    assert any("episode/return" in r for r in first)
    assert (tmp_path / "tb").is_dir()  # "both" keeps TensorBoard too

    runs = [r for r in _records(files[0]) if r.WhichOneof("record_type") == "run"]
    config = {item.key: json.loads(item.value_json) for item in runs[0].run.config.update}
    assert config["env"]["id"] == "minigrid:DoorKey-5x5" and config["run"]["logger"] == "both"
