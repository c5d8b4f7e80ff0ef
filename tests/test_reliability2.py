"""The second reliability battery (issue 24): one process per folder, SIGTERM as Ctrl-C, redaction in every
table, the last tracebacks and silent acceptances, doctor's counter check. One test (or more) per finding.

Real processes where the finding is about processes (a second ``sensei`` on a busy folder, SIGTERM);
the CLI in-process otherwise (:func:`reliability_helpers.cli`).
"""

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

pytest.importorskip("minigrid")

from fake_vlm_server import FakeVLMServer, ServerState, make_run  # noqa: E402
from kill_helpers import SUBPROCESS_ENV  # noqa: E402
from reliability_helpers import ENV, QUICK_FLAGS, assert_consistent, cli, error_line  # noqa: E402
from sensei import paths  # noqa: E402
from sensei.rundir import (
    RunFolder,  # noqa: E402
    label_store_path,  # noqa: E402
)
from sensei.utils import read_jsonl  # noqa: E402

KEY = "sk-test-Zq8xWvT3kLmN4pRs7uYb2cEf"  # a throwaway key; conftest forgets it after each test


def _sensei(*argv, env=None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "sensei.cli", *map(str, argv)],
                            env={**SUBPROCESS_ENV, **(env or {})}, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _wait_for(what, condition, proc: subprocess.Popen | None = None, timeout: float = 180) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if condition():
            return
        if proc is not None and proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the process ended (exit {proc.returncode}) before {what}: {out[-1500:]} {err[-1500:]}")
        time.sleep(0.2)
    pytest.fail(f"no {what} within {timeout} s")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.communicate()


def _sensei_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("sensei:")]


def _annotate_argv(run_dir, url, *extra):
    return ["annotate", run_dir, "--base-url", url, "--api-key-env", "SENSEI_TEST_KEY", "--prompt", "robodesk",
            "--no-progress", "--env", ENV, *extra]


def _pair_answers(state: ServerState) -> list[tuple]:
    return [key for key in state.answered_keys() if key[0] >= 0]  # the context question's key is (-1, -1, -1)


def _stored_requests(run_dir, job="openai") -> tuple[int, int]:
    """(request rows, distinct (pair, view)) of a job's store."""
    db = sqlite3.connect(label_store_path(run_dir, job))
    try:
        return db.execute("SELECT COUNT(*), COUNT(DISTINCT pair_id || '/' || view) FROM requests").fetchone()
    finally:
        db.close()


# 1. One process per run folder --------------------------------------------------------------------
def test_1_a_second_train_is_refused_at_once_and_sigterm_checkpoints_the_first(tmp_path, capsys):
    run_dir = tmp_path / "run dir é"
    def train(steps):
        return ["train", "--behavior", "p2e", "--run-dir", run_dir, *QUICK_FLAGS, "--steps", steps,
                "--set", "run.checkpoint_every=1000000", "--set", "run.log_every=8"]

    argv = train(10**6)
    first = _sensei(*argv)
    try:
        _wait_for("metrics", lambda: len(read_jsonl(run_dir / "metrics.jsonl")) >= 3, first)
        second = subprocess.run([sys.executable, "-m", "sensei.cli", *map(str, argv)], env=SUBPROCESS_ENV,
                                capture_output=True, text=True, timeout=60)  # refused at once, or it fails here
        line = error_line(second.returncode, second.stderr, "in use", f"process {first.pid}", "sensei train")
        assert "kill" in line
        assert first.poll() is None  # the first goes on, unharmed
        rows = len(read_jsonl(run_dir / "metrics.jsonl"))
        _wait_for("more metrics", lambda: len(read_jsonl(run_dir / "metrics.jsonl")) > rows, first)
        assert not (run_dir / paths.CHECKPOINT_FILE).exists()  # no checkpoint yet: everything so far rides on SIGTERM
        first.send_signal(signal.SIGTERM)
        _, err = first.communicate(timeout=120)
    finally:
        _stop(first)
    assert first.returncode == 143, err[-2000:]
    assert "Traceback" not in err
    assert _sensei_lines(err) == ["sensei: terminated (SIGTERM); re-run the same command to resume"]
    counters = assert_consistent(run_dir)
    logged = [r["env_steps"] for r in read_jsonl(run_dir / "metrics.jsonl")]
    assert counters["env_steps"] >= logged[-1] > 0  # nothing that was logged is lost
    rc, out, err = cli(train(counters["env_steps"] + 16), capsys)
    assert rc == 0, err
    assert f"resumed {run_dir} at step {counters['env_steps']}" in out
    assert_consistent(run_dir, counters["env_steps"] + 16)


def test_1_a_lock_left_by_a_killed_process_never_blocks(tmp_path, capsys):
    from sensei import guard

    run_dir = tmp_path / "run"
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from sensei import guard; "
                               "guard.acquire(sys.argv[1]); print('held', flush=True); time.sleep(600)", str(run_dir)],
                              env=SUBPROCESS_ENV, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        assert guard.is_held_elsewhere(run_dir)
        rc, _, err = cli(["collect", "--run-dir", run_dir, *QUICK_FLAGS, "--steps", 8], capsys)
        error_line(rc, err, "in use", f"process {holder.pid}")
        assert not (run_dir / "replay").exists()
    finally:
        holder.kill()  # kill -9: the kernel drops the lock with the process
        holder.wait()
    assert not guard.is_held_elsewhere(run_dir)
    rc, out, err = cli(["collect", "--run-dir", run_dir, *QUICK_FLAGS, "--steps", 8], capsys)
    assert rc == 0, err
    assert "collected 8 steps" in out


def test_1_the_lock_is_re_entrant_within_a_process_and_counts_its_holds(tmp_path):
    from reliability_helpers import QUICK
    from sensei import guard
    from sensei.config import load_config
    from sensei.run import TrainingRun

    cfg = load_config("debug", [f"env.id={ENV}", "run.steps=8", *[f"{k}={v}" for k, v in QUICK.items()]])
    with guard.hold(tmp_path, "pipeline folder"):
        with guard.hold(tmp_path):
            TrainingRun(cfg, tmp_path).run()  # a runner that drives the folder it holds: no deadlock
        assert guard._key(tmp_path) in guard._HELD  # the outer hold still holds
    assert guard._key(tmp_path) not in guard._HELD
    assert guard.holder(tmp_path)["pid"] == os.getpid()


def test_1_two_annotate_processes_on_one_job_pay_each_pair_once(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SENSEI_TEST_KEY", KEY)
    make_run(tmp_path, episodes=4)
    state = ServerState(latency=0.4)
    srv = FakeVLMServer(state).start()
    try:
        argv = _annotate_argv(tmp_path, srv.base_url, "--pairs", 60, "--concurrency", 4)
        first = _sensei(*argv, env={"SENSEI_TEST_KEY": KEY})
        try:
            _wait_for("answers", lambda: len(_pair_answers(state)) >= 4, first)
            rc, _, err = cli(argv, capsys)
            error_line(rc, err, "annotation job", "in use", f"process {first.pid}")
            out, err = first.communicate(timeout=180)
        finally:
            _stop(first)
    finally:
        srv.stop()
    assert first.returncode == 0, err[-2000:]
    answers = _pair_answers(state)
    assert len(answers) == len(set(answers)) == 60  # not one pair paid twice
    assert _stored_requests(tmp_path) == (60, 60)


# 2. SIGTERM is Ctrl-C --------------------------------------------------------------------------
def test_2_sigterm_mid_annotate_stores_the_answers_in_flight_and_resumes(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SENSEI_TEST_KEY", KEY)
    make_run(tmp_path, episodes=4)
    state = ServerState(latency=1.0)
    srv = FakeVLMServer(state).start()
    try:
        argv = _annotate_argv(tmp_path, srv.base_url, "--pairs", 40, "--concurrency", 4)
        proc = _sensei(*argv, env={"SENSEI_TEST_KEY": KEY})
        try:
            _wait_for("answers", lambda: len(_pair_answers(state)) >= 6, proc)
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=60)
        finally:
            _stop(proc)
        assert proc.returncode == 143, err[-2000:]
        assert "Traceback" not in err
        lines = _sensei_lines(err)  # first what it does while the replies in flight arrive (issue 34), then the end
        assert lines[-1] == "sensei: terminated (SIGTERM); re-run the same command to resume"
        assert lines[:-1] in ([], ["sensei: stopping (SIGTERM): storing the replies in flight as they arrive, for up "
                                   "to 60 s; SIGTERM again to stop now"])
        paid = len(_pair_answers(state))
        assert 6 <= paid < 40
        assert _stored_requests(tmp_path) == (paid, paid)  # every answer the server sent is stored
        state.latency = 0.0
        rc, _, err = cli(argv, capsys)
        assert rc == 0, err
    finally:
        srv.stop()
    answers = _pair_answers(state)
    assert len(answers) == len(set(answers)) == 40
    assert _stored_requests(tmp_path) == (40, 40)


# 3. The key is never stored, whole or without its prefix -------------------------------------------
def test_3_a_key_echoed_in_200_replies_is_absent_from_every_file_of_the_run(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SENSEI_TEST_KEY", KEY)
    make_run(tmp_path, episodes=2)
    srv = FakeVLMServer(ServerState(echo_key=True)).start()
    try:
        rc, out, err = cli(["annotate", tmp_path, "--base-url", srv.base_url, "--api-key-env", "SENSEI_TEST_KEY",
                            "--prompt", "general", "--pairs", 6, "--no-progress", "--env", ENV], capsys)
    finally:
        srv.stop()
    assert rc == 0, err
    stripped = KEY.removeprefix("sk-")
    assert stripped not in out + err
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert any(p.name == "labels.sqlite" for p in files)
    for path in files:
        data = path.read_bytes()
        assert stripped.encode() not in data and KEY[8:24].encode() not in data, path
    db = sqlite3.connect(label_store_path(tmp_path, "openai"))
    context = json.loads(db.execute("SELECT value FROM meta WHERE key = 'context'").fetchone()[0])
    labels = db.execute("SELECT COUNT(*) FROM pairs WHERE status = 'done'").fetchone()[0]
    db.close()
    assert "Bearer sk-***, i.e. ***" in context[0] and labels == 6  # redacted, and the answers still parse


def test_3_any_piece_of_the_key_of_eight_characters_is_redacted():
    from sensei.errors import redact, register_secret

    register_secret(KEY)
    assert redact(f"a {KEY} b") == "a sk-*** b"
    assert redact(f"x {KEY[3:]} y {KEY[5:17]} z {KEY[10:17]}") == f"x *** y *** z {KEY[10:17]}"
    assert redact("nothing secret here") == "nothing secret here"


# 4. Tracebacks that are one line now -------------------------------------------------------------------
def test_4_malformed_json_in_the_context_turn_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SENSEI_TEST_KEY", KEY)
    make_run(tmp_path, episodes=2)
    srv = FakeVLMServer(ServerState(malformed_context=True)).start()
    try:
        rc, _, err = cli(["annotate", tmp_path, "--base-url", srv.base_url, "--api-key-env", "SENSEI_TEST_KEY",
                          "--prompt", "general", "--pairs", 4, "--retries", 0, "--no-progress", "--env", ENV], capsys)
    finally:
        srv.stop()
    error_line(rc, err, "context question", "malformed JSON", srv.base_url, "re-run")


def test_4_annotate_on_a_full_disk_is_one_line_and_resumes(tmp_path, monkeypatch, capsys):
    make_run(tmp_path, episodes=4)
    argv = ["annotate", tmp_path, "--annotator", "oracle", "--pairs", 300, "--no-progress", "--env", ENV]
    rc, _, err = cli([*argv, "--limit", 2], capsys)
    assert rc == 0, err
    real_connect = sqlite3.connect

    def full(*args, **kwargs):  # the store cannot grow by one page: SQLITE_FULL, as on a full disk
        db = real_connect(*args, **kwargs)
        db.execute(f"PRAGMA max_page_count = {max(db.execute('PRAGMA page_count').fetchone()[0], 1)}")
        return db

    monkeypatch.setattr(sqlite3, "connect", full)
    rc, _, err = cli(argv, capsys)
    error_line(rc, err, "no space left", str(label_store_path(tmp_path, "oracle")), "re-run")
    monkeypatch.setattr(sqlite3, "connect", real_connect)
    rc, out, err = cli(argv, capsys)
    assert rc == 0, err
    assert "pending 0" in out
    rows, distinct = _stored_requests(tmp_path, "oracle")
    assert rows == distinct == 300


def test_4_an_experiment_spec_with_a_yaml_syntax_error_is_one_line(tmp_path, capsys):
    spec = tmp_path / "s.yaml"
    spec.write_text("envs: [minigrid:DoorKey-5x5\nmethods: [p2e]\nsteps: 64\n")
    rc, _, err = cli(["experiment", spec], capsys)
    error_line(rc, err, str(spec), "not valid YAML", "line 2")
    assert not (tmp_path / "s").exists()


def test_4_a_bad_override_in_an_experiment_spec_fails_before_ray_starts(tmp_path, monkeypatch, capsys):
    import ray

    def no_ray(*args, **kwargs):
        raise AssertionError("Ray was started for a spec that cannot run")

    monkeypatch.setattr(ray, "init", no_ray)
    spec = tmp_path / "s.yaml"
    spec.write_text("envs: [minigrid:DoorKey-5x5]\nmethods: [p2e]\nsteps: 64\npresets: [debug]\n"
                    "overrides: [agent.train_ratio=abc]\n")
    rc, _, err = cli(["experiment", spec], capsys)
    error_line(rc, err, "overrides", "agent.train_ratio", "abc")
    assert not (tmp_path / "s").exists()


# 5. No hang on a huge --pairs --------------------------------------------------------------------------
def test_5_more_pairs_than_exist_is_one_line_in_under_a_second(tmp_path, capsys):
    make_run(tmp_path, episodes=4)  # 100 steps in 4 episodes: 3,750 pairs of two episodes

    def hung(signum, frame):
        raise TimeoutError("sampling 10**12 pairs did not stop")

    previous = signal.signal(signal.SIGALRM, hung)
    signal.alarm(20)
    try:
        started = time.time()
        rc, _, err = cli(["annotate", tmp_path, "--annotator", "oracle", "--pairs", 10**12, "--no-progress",
                          "--env", ENV], capsys)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    error_line(rc, err, "3,750 distinct pairs", "at most 3750")
    assert time.time() - started < 1.5
    assert not label_store_path(tmp_path, "oracle").exists()


def test_5_the_pair_count_matches_what_sampling_can_draw(tmp_path):
    import itertools

    from sensei.data.chunks import load_chunk, save_chunk
    from sensei.labeling.pairs import count_pairs, index_steps, sample_pairs

    make_run(tmp_path, episodes=3, episode_len=6, chunk_len=6)
    path = tmp_path / "replay/stream0/000000.npz"
    chunk = load_chunk(path)
    chunk["frames/main"][1:4] = chunk["frames/main"][0]  # identical frames within and across episodes
    save_chunk(path, chunk)
    path = tmp_path / "replay/stream0/000001.npz"
    chunk = load_chunk(path)
    chunk["frames/main"][0] = load_chunk(tmp_path / "replay/stream0/000000.npz")["frames/main"][0]
    save_chunk(path, chunk)
    index = index_steps(tmp_path)
    for same_episode, contrastive in itertools.product((False, True), (0.0, 1.0)):
        brute = sum(1 for i, j in itertools.combinations(range(len(index)), 2)
                    if index.frame_hashes[i] != index.frame_hashes[j]
                    and (same_episode or index.episodes[i] != index.episodes[j])
                    and (contrastive < 1 or (index.oracle_scores[i] > 0.5) != (index.oracle_scores[j] > 0.5)))
        kw = dict(contrastive=contrastive, threshold=0.5, same_episode=same_episode)
        assert count_pairs(index, **kw) == brute
        assert len(sample_pairs(index, 10**9, seed=0, **kw)) <= brute


# 6. Silent acceptances ------------------------------------------------------------------------------
def test_6_a_batch_length_no_stream_can_hold_is_refused_before_any_work(tmp_path, capsys):
    run_dir = tmp_path / "run"
    rc, _, err = cli(["collect", "--run-dir", run_dir, *QUICK_FLAGS, "--steps", 120, "--set", "run.prefill=16",
                      "--set", "agent.batch_length=1000000"], capsys)
    error_line(rc, err, "agent.batch_length=1000000", "0 updates")
    assert not (run_dir / "replay").exists()


@pytest.mark.parametrize("damage", ["empty", "tableless"])
def test_6_a_zero_byte_or_tableless_label_store_is_refused_as_damaged(tmp_path, capsys, damage):
    make_run(tmp_path, episodes=4)
    argv = ["annotate", tmp_path, "--annotator", "oracle", "--pairs", 20, "--no-progress", "--env", ENV]
    assert cli(argv, capsys)[0] == 0
    store = label_store_path(tmp_path, "oracle")
    for suffix in ("", "-wal", "-shm"):
        store.with_name(store.name + suffix).unlink(missing_ok=True)
    if damage == "empty":
        store.write_bytes(b"")
    else:
        db = sqlite3.connect(store)
        db.execute("CREATE TABLE other (x)")
        db.commit()
        db.close()
    rc, _, err = cli(argv, capsys)
    error_line(rc, err, str(store), "doctor")
    assert store.stat().st_size == (0 if damage == "empty" else store.stat().st_size)
    rc, out, _ = cli(["doctor", tmp_path], capsys)
    assert rc == 1 and "labels.sqlite" in out


# 7. doctor compares the checkpoint's counters with the replay ----------------------------------------
def test_7_doctor_reports_a_replay_written_by_two_processes(tmp_path, capsys):
    import shutil

    from sensei.data import chunks

    run_dir = tmp_path / "run"
    argv = ["collect", "--run-dir", run_dir, *QUICK_FLAGS, "--steps", 24, "--set", "replay.chunk=4"]
    assert cli(argv, capsys)[0] == 0
    rc, out, _ = cli(["doctor", run_dir], capsys)
    assert rc == 0 and "0 problem(s)" in out
    steps = RunFolder(run_dir).counters()["env_steps"]
    # What the second process of case 1 left: chunks of its own streams, written before the first's checkpoint.
    checkpoint_time = (run_dir / paths.CHECKPOINT_FILE).stat().st_mtime
    for seq, source in enumerate(chunks.list_chunks(run_dir)[:2]):
        other = chunks.chunk_path(run_dir, "0123456789ab-0", seq)
        other.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(source, other)
        os.utime(other, (checkpoint_time - 5, checkpoint_time - 5))
    chunks.list_chunks(run_dir)[-1].unlink()  # and it deleted one of the first's
    rc, out, _ = cli(["doctor", run_dir], capsys)
    assert rc == 1
    assert f"the checkpoint counts {steps} env steps" in out and "in 2 chunk(s) it does not count" in out
    assert "two processes" in out and "1 chunk(s) it counts are missing" in out


def test_7_chunks_written_after_the_checkpoint_are_no_problem(tmp_path, capsys):
    from sensei.data import chunks

    run_dir = tmp_path / "run"
    code = cli(["collect", "--run-dir", run_dir, *QUICK_FLAGS, "--steps", 24, "--set", "replay.chunk=4"], capsys)[0]
    assert code == 0
    source = chunks.list_chunks(run_dir)[0]  # a kill -9 after the checkpoint leaves uncounted, newer chunks
    other = chunks.chunk_path(run_dir, source.parent.name, 99)
    other.write_bytes(source.read_bytes())
    rc, out, _ = cli(["doctor", run_dir], capsys)
    assert rc == 0 and "0 problem(s)" in out
