"""The ten findings of the reliability battery (issue 15), one or more tests each.

Kills are simulated in-process at exact moments (:class:`reliability_helpers.Killed`); the random
kill -9 trials are in test_faults.py, the corruption matrix in test_corruption.py.
"""

import errno
import os
import shutil
import socket
import sqlite3
import stat

import pytest
import torch

pytest.importorskip("minigrid")

from fake_vlm_server import FakeVLMServer, ServerState, make_run  # noqa: E402
from reliability_helpers import (  # noqa: E402
    ENV,
    QUICK,
    QUICK_FLAGS,
    Killed,
    assert_consistent,
    cli,
    error_line,
    garble,
    kill_at_checkpoint,
    replay_steps,
)
from sensei import paths  # noqa: E402
from sensei.config import load_config, save_config  # noqa: E402
from sensei.errors import ConfigError, SenseiError  # noqa: E402
from sensei.motif import RewardNet, save_reward_model  # noqa: E402
from sensei.motif.model import Architecture  # noqa: E402
from sensei.run import TrainingRun  # noqa: E402
from sensei.stages import STAGES, Pipeline  # noqa: E402
from sensei.utils import read_jsonl  # noqa: E402


def quick_cfg(steps, *extra):
    return load_config("debug", [f"env.id={ENV}", f"run.steps={steps}", "behavior.name=p2e",
                                 *[f"{k}={v}" for k, v in QUICK.items()], *extra])


# 1. Duplicate rows in metrics.jsonl after a kill before the first checkpoint ---------------------
def test_1_a_kill_before_the_first_checkpoint_leaves_no_duplicate_log_rows(tmp_path, monkeypatch):
    cfg = quick_cfg(48, "run.log_every=8", "run.checkpoint_every=1000")
    with kill_at_checkpoint(monkeypatch, 1), pytest.raises(Killed):
        TrainingRun(cfg, tmp_path).run()
    assert [r["env_steps"] for r in read_jsonl(tmp_path / "metrics.jsonl")][-1] == 48
    TrainingRun(cfg, tmp_path).run()
    assert_consistent(tmp_path, 48)


# 2. The replay gets ahead of the checkpoint; a full disk; a finished run re-run ----------------
def test_2_a_kill_between_replay_and_checkpoint_leaves_no_steps_past_the_checkpoint(tmp_path, monkeypatch):
    cfg = quick_cfg(40, "replay.chunk=4", "run.checkpoint_every=16")
    with kill_at_checkpoint(monkeypatch, 2), pytest.raises(Killed):  # dies at step 32; the checkpoint says 16
        TrainingRun(cfg, tmp_path).run()
    assert replay_steps(tmp_path)[0] > 16
    TrainingRun(cfg, tmp_path).run()
    assert_consistent(tmp_path, 40)


def test_2_a_finished_run_re_run_does_nothing_and_adds_no_stream(tmp_path, capsys):
    cfg = quick_cfg(24)
    TrainingRun(cfg, tmp_path).run()
    before = replay_steps(tmp_path)
    rc, out, err = cli(["train", "--behavior", "p2e", "--run-dir", tmp_path, *QUICK_FLAGS, "--steps", 24], capsys)
    assert rc == 0, err
    assert replay_steps(tmp_path) == before
    assert "nothing to do" in out
    assert_consistent(tmp_path, 24)


def test_2_a_full_disk_is_one_line_and_the_re_run_after_freeing_space_is_consistent(tmp_path, monkeypatch, capsys):
    run_dir = tmp_path / "run"
    real_fsync = os.fsync

    def full_once_checkpointed(fd):  # the disk fills up after the first checkpoint
        if (run_dir / paths.CHECKPOINT_FILE).exists():
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_fsync(fd)

    argv = ["train", "--behavior", "p2e", "--run-dir", run_dir, *QUICK_FLAGS, "--steps", 48,
            "--set", "run.checkpoint_every=16", "--set", "replay.chunk=4"]
    monkeypatch.setattr(os, "fsync", full_once_checkpointed)
    rc, _, err = cli(argv, capsys)
    error_line(rc, err, "no space left", str(run_dir))
    monkeypatch.setattr(os, "fsync", real_fsync)
    rc, _, err = cli(argv, capsys)
    assert rc == 0, err
    assert_consistent(run_dir, 48)


# 3. A typo does not pin the run folder --------------------------------------------------------
def test_3_a_typo_in_the_env_id_leaves_the_run_folder_usable(tmp_path, capsys):
    run_dir = tmp_path / "run"
    rc, _, err = cli(["collect", "--run-dir", run_dir, *QUICK_FLAGS, "--env", "minigrid:NoSuch-9x9", "--steps", 8],
                     capsys)
    error_line(rc, err, "NoSuch")
    rc, out, err = cli(["collect", "--run-dir", run_dir, *QUICK_FLAGS, "--steps", 8], capsys)
    assert rc == 0, err
    assert "collected 8 steps" in out


def test_3_a_typo_in_a_pipeline_leaves_its_folder_usable(tmp_path, capsys):
    from sensei.cli import build_parser
    from sensei.cli.args import config_from_args
    from sensei.cli.stages import PIPELINE_DEFAULTS, PIPELINE_FLAGS

    root = tmp_path / "pipe"
    flags = ["--preset", "debug", "--no-progress", "--collect-steps", 8, "--set", "env.max_steps=30"]
    rc, _, err = cli(["pipeline", "--run-dir", root, "--env", "minigrid:NoSuch-9x9", *flags], capsys)
    error_line(rc, err, "NoSuch")
    args = build_parser().parse_args(["pipeline", "--run-dir", str(root), "--env", ENV, *map(str, flags)])
    corrected = config_from_args(args, {"run.progress": False, "annotate.progress": False}, flags=PIPELINE_FLAGS,
                                 defaults=PIPELINE_DEFAULTS)  # what the corrected command resolves to
    Pipeline(root, corrected)


# 4. The pipeline cannot get stuck ----------------------------------------------------------------
def test_4_an_annotate_stage_that_labelled_nothing_is_not_done(tmp_path):
    cfg = load_config("debug", [f"env.id={ENV}", "env.max_steps=1000", "pipeline.collect_steps=10",
                                "annotate.annotator=oracle", "annotate.pairs=20", "run.progress=false",
                                "annotate.progress=false", "agent.threads=1"])
    pipe = Pipeline(tmp_path, cfg)  # one episode of 10 steps: no pair of two episodes exists
    with pytest.raises(SenseiError, match="annotate"):
        pipe.run()
    import json

    assert json.loads((tmp_path / "pipeline.json").read_text())["done"] == ["collect"]


def test_4_more_steps_extend_a_finished_pipeline_from_the_stage_they_change(tmp_path):
    def cfg(*extra):
        return load_config("debug", [f"env.id={ENV}", "pipeline.collect_steps=20", *extra])

    finished = Pipeline(tmp_path, cfg())
    finished.tracker.done = list(STAGES)
    finished.tracker.save()
    assert Pipeline(tmp_path, cfg("pipeline.explore_steps=6000")).tracker.done == ["collect", "annotate", "distill"]
    assert Pipeline(tmp_path, cfg("pipeline.collect_steps=40")).tracker.done == []
    with pytest.raises(ConfigError, match="collect_steps"):
        Pipeline(tmp_path, cfg("pipeline.collect_steps=10"))  # fewer steps is not an extension


# 5. Silent loss and silent wrong results -------------------------------------------------------
def test_5_a_label_store_deleted_mid_job_stops_the_job(tmp_path, monkeypatch, capsys):
    from sensei.labeling.annotators import OracleAnnotator
    from sensei.rundir import label_store_path

    make_run(tmp_path, episodes=4)
    original = OracleAnnotator.annotate
    answered = {"n": 0}

    async def deleting(self, query):
        answered["n"] += 1
        if answered["n"] == 10:
            for suffix in ("", "-wal", "-shm"):
                path = label_store_path(tmp_path, "oracle").with_name("labels.sqlite" + suffix)
                if path.exists():
                    path.unlink()
        return await original(self, query)

    monkeypatch.setattr(OracleAnnotator, "annotate", deleting)
    rc, _, err = cli(["annotate", tmp_path, "--annotator", "oracle", "--pairs", 40, "--concurrency", 1,
                      "--no-progress", "--env", ENV], capsys)
    error_line(rc, err, "labels.sqlite")


def _oracle_labels(run_dir, capsys, pairs=30):
    rc, _, err = cli(["annotate", run_dir, "--annotator", "oracle", "--pairs", pairs, "--no-progress",
                      "--env", ENV], capsys)
    assert rc == 0, err


def test_5_distill_on_a_copied_run_reads_the_copy(tmp_path, capsys):
    import json

    original, copy = tmp_path / "a", tmp_path / "b"
    make_run(original, episodes=4)
    _oracle_labels(original, capsys)
    shutil.copytree(original, copy)
    make_run(original, episodes=4, seed=1)  # the original's steps change after the copy
    rc, _, err = cli(["distill", copy, "--epochs", 1, "--no-progress"], capsys)
    assert rc == 0, err
    stores = json.loads((copy / "motif" / "metadata.json").read_text())["label_source"]["stores"]
    assert [s["run_dir"] for s in stores] == [str(copy.resolve())]


def _reward_model(folder, env):
    net = RewardNet(Architecture(input_size=(16, 16), channels_max=4, vector_dim=0))
    save_reward_model(folder, net, {"env": env, "train_view": "main", "reward_stats": {"mean": 0.0, "std": 1.0}})
    return folder


def test_5_a_reward_model_of_another_env_is_refused_unless_allowed(tmp_path, capsys):
    motif = _reward_model(tmp_path / "motif", "minigrid:KeyCorridorS3R1")
    run_dir = tmp_path / "run"
    argv = ["explore", "--motif", motif, "--run-dir", run_dir, *QUICK_FLAGS, "--steps", 0]
    rc, _, err = cli(argv, capsys)
    error_line(rc, err, "minigrid:KeyCorridorS3R1", ENV, "--allow-env-mismatch")
    rc, _, err = cli(argv + ["--allow-env-mismatch"], capsys)
    assert rc == 0, err

    replay = tmp_path / "replay"
    make_run(replay, episodes=2)
    save_config(load_config("default", [f"env.id={ENV}"]), replay / "config.yaml")
    rc, _, err = cli(["relabel", replay, "--motif", motif, "--no-progress"], capsys)
    error_line(rc, err, "--allow-env-mismatch")
    rc, _, err = cli(["relabel", replay, "--motif", motif, "--no-progress", "--allow-env-mismatch"], capsys)
    assert rc == 0, err


def test_5_relabel_notices_a_chunk_corrupted_after_it_was_relabelled(tmp_path, capsys):
    motif = _reward_model(tmp_path / "motif", ENV)
    run_dir = tmp_path / "run"
    make_run(run_dir, episodes=4)
    argv = ["relabel", run_dir, "--motif", motif, "--no-progress"]
    assert cli(argv, capsys)[0] == 0
    garble(run_dir / "replay" / "stream0" / "000001.npz", "garble")
    rc, _, err = cli(argv, capsys)
    error_line(rc, err, "000001.npz", "doctor")


# 6. Tracebacks instead of one line: the corruption matrix in test_corruption.py, and -----------
def test_6_run_dir_that_is_a_file_or_under_a_file_is_one_line(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    for run_dir in (afile, afile / "run"):
        rc, _, err = cli(["collect", "--run-dir", run_dir, *QUICK_FLAGS, "--steps", 8], capsys)
        error_line(rc, err, str(afile))


def test_6_a_read_only_file_system_is_one_line(tmp_path, monkeypatch, capsys):
    import tempfile

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), kwargs.get("dir", args[0] if args else None))

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    rc, _, err = cli(["collect", "--run-dir", tmp_path / "run", *QUICK_FLAGS, "--steps", 8], capsys)
    error_line(rc, err, "read-only", str(tmp_path / "run"))


def test_6_env_check_out_a_file_is_one_line(tmp_path, capsys):
    out = tmp_path / "afile"
    out.write_text("x")
    rc, _, err = cli(["env-check", ENV, "--steps", 5, "--out", out], capsys)
    error_line(rc, err, str(out))


def test_6_a_zero_batch_size_is_refused_before_any_work(tmp_path, capsys):
    rc, _, err = cli(["train", "--run-dir", tmp_path / "run", *QUICK_FLAGS, "--steps", 8,
                      "--set", "agent.batch_size=0"], capsys)
    error_line(rc, err, "agent.batch_size")
    assert not (tmp_path / "run").exists()


# 7. Inputs accepted that should not be -----------------------------------------------------------
def test_7_negative_steps_are_refused(tmp_path, capsys):
    rc, _, err = cli(["collect", "--run-dir", tmp_path / "run", *QUICK_FLAGS, "--steps", -5], capsys)
    error_line(rc, err, "run.steps")
    assert not (tmp_path / "run" / paths.CHECKPOINT_FILE).exists()
    rc, _, err = cli(["pipeline", "--run-dir", tmp_path / "pipe", "--preset", "debug", "--collect-steps", -5], capsys)
    error_line(rc, err, "pipeline.collect_steps")
    assert not (tmp_path / "pipe" / "pipeline.json").exists()


def test_7_a_misspelt_baseline_is_refused_before_collecting(tmp_path, capsys):
    rc, _, err = cli(["pipeline", "--run-dir", tmp_path / "pipe", "--preset", "debug", "--baselines", "p2x"], capsys)
    error_line(rc, err, "p2x", "p2e")
    assert not (tmp_path / "pipe" / "collect").exists()


@pytest.mark.parametrize("override", [
    "agent.unimix=1.5", "agent.discount=1.2", "agent.lambda_=-0.1", "agent.model_lr=0", "agent.horizon=0",
    "agent.train_ratio=0", "agent.stoch=0", "agent.threads=0", "agent.deter=0", "agent.retnorm_high=150",
    "behavior.quantile=1.5", "replay.chunk=0", "replay.capacity=0", "run.log_every=0",
    "run.checkpoint_every=0", "run.prefill=-1", "run.eval_every=-1", "env.max_steps=0",
    "annotate.contrastive=1.5", "annotate.temperature=-1", "annotate.retries=-1", "annotate.timeout=0",
    "annotate.limit=-1", "annotate.rate_limit=0", "distill.lr=0", "distill.weight_decay=-1", "distill.pool=0",
    "distill.grid_lr=[1e-4,-1]", "distill.channels_max=0", "pipeline.finetune_steps=-1",
    "pipeline.baselines=[p2e,nosuch]", "annotate.annotator=orcale"])
def test_7_out_of_range_values_are_config_errors(override):
    with pytest.raises(ConfigError, match=override.split("=")[0].replace(".", r"\.")):
        load_config("debug", [override])


# 8. A refused connection names the URL and the reason ------------------------------------------------
def test_8_a_refused_connection_names_the_url_and_the_reason(tmp_path, monkeypatch, capsys):
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]  # closed once the block ends: nothing listens there
    make_run(tmp_path, episodes=2)
    url = f"http://127.0.0.1:{port}/v1"
    rc, _, err = cli(["annotate", tmp_path, "--base-url", url, "--prompt", "general", "--pairs", 4, "--retries", 0,
                      "--no-progress", "--env", ENV], capsys)
    error_line(rc, err, f"127.0.0.1:{port}", "refused")


# 9. The API key is never printed or stored ---------------------------------------------------------
def test_9_a_key_echoed_by_the_server_is_redacted_everywhere(tmp_path, monkeypatch, capsys):
    from sensei.rundir import label_store_path

    secret = "sk-reject-0123456789abcdefghij"
    monkeypatch.setenv("SENSEI_TEST_KEY", secret)
    make_run(tmp_path, episodes=2)
    srv = FakeVLMServer(ServerState()).start()
    try:
        rc, out, err = cli(["annotate", tmp_path, "--base-url", srv.base_url, "--api-key-env", "SENSEI_TEST_KEY",
                            "--prompt", "robodesk", "--pairs", 4, "--no-progress", "--env", ENV], capsys)
    finally:
        srv.stop()
    line = error_line(rc, err, "HTTP 401", "Incorrect API key")
    assert secret not in out + err and "sk-reject" not in line
    # A job whose first request failed leaves no label store behind (issue 34); nothing anywhere holds the key.
    assert not label_store_path(tmp_path, "openai").exists()
    for path in tmp_path.rglob("*"):
        assert not path.is_file() or secret.encode() not in path.read_bytes()


def test_9_redaction_covers_sk_tokens_and_registered_secrets():
    from sensei.errors import SenseiError, redact, register_secret

    register_secret("hunter2-long-secret")
    text = "key sk-proj-ABCdef0123456789xyz and hunter2-long-secret, not sk-1"
    assert redact(text) == "key sk-*** and ***, not sk-1"
    assert "hunter2" not in str(SenseiError(text))


# 10. Minor ---------------------------------------------------------------------------------------
def test_10_a_changed_model_size_is_reported_as_the_size(tmp_path):
    save_config(quick_cfg(8), tmp_path / "config.yaml")
    with pytest.raises(ConfigError) as info:
        TrainingRun(quick_cfg(8, "agent.size=tiny"), tmp_path)
    assert "agent.size: 'debug' -> 'tiny'" in str(info.value)
    assert "agent.deter" not in str(info.value)


def test_10_atomic_writes_keep_the_umask_mode(tmp_path):
    from sensei.utils import atomic_write_text

    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o644


def test_10_distill_says_when_it_resumes(tmp_path, capsys):
    make_run(tmp_path, episodes=4)
    _oracle_labels(tmp_path, capsys)
    assert cli(["distill", tmp_path, "--epochs", 1, "--no-progress"], capsys)[0] == 0
    rc, out, err = cli(["distill", tmp_path, "--epochs", 2, "--no-progress"], capsys)
    assert rc == 0, err
    assert "resumed" in out and "epoch 1" in out


def test_label_store_readers_find_the_replay_next_to_the_store_even_if_meta_points_elsewhere(tmp_path):
    from sensei.motif.data import load_preferences
    from sensei.rundir import label_store_path

    make_run(tmp_path / "a", episodes=4)
    from sensei.phases import annotate

    annotate(tmp_path / "a", annotator="oracle", pairs=20, progress=False)
    db = sqlite3.connect(label_store_path(tmp_path / "a", "oracle"))
    db.execute("UPDATE meta SET value = '/nonexistent/elsewhere' WHERE key = 'run_dir'")
    db.commit()
    db.close()
    data = load_preferences([label_store_path(tmp_path / "a", "oracle")])
    assert len(data) > 0 and data.sources[0]["run_dir"] == str((tmp_path / "a").resolve())


def test_resume_falls_back_to_the_previous_checkpoint_with_a_warning(tmp_path, capsys):
    cfg = quick_cfg(32, "run.checkpoint_every=16")
    TrainingRun(cfg, tmp_path).run()
    assert (tmp_path / "checkpoints" / "previous.pt").exists()
    garble(tmp_path / paths.CHECKPOINT_FILE, "truncate")
    counters = TrainingRun(quick_cfg(48, "run.checkpoint_every=16"), tmp_path).run()
    assert counters["env_steps"] == 48
    assert "previous" in capsys.readouterr().err
    assert_consistent(tmp_path, 48)
    torch.load(tmp_path / paths.CHECKPOINT_FILE, weights_only=False)
