"""Annotation that fails loudly and loses no pair (issue 34, items 1-8, 16), against the local
OpenAI-compatible server in its good, chatty, protocol-fault, huge, refusing and slow modes."""

import os
import signal
import sqlite3
import threading
import time

import pytest

from fake_vlm_server import CHATTY, FakeVLMServer, Faults, ServerState, make_run
from sensei.cli import main
from sensei.labeling.replies import RAW_CAP
from sensei.rundir import label_store_path


def rows(run_dir, job="openai"):
    db = sqlite3.connect(label_store_path(run_dir, job))
    pairs = db.execute("SELECT id, ref_a, ref_b, swapped, status, label FROM pairs ORDER BY id").fetchall()
    requests = db.execute("SELECT pair_id, answer, raw, attempts, error FROM requests ORDER BY id").fetchall()
    db.close()
    return pairs, requests


def expected(refs, ref_a, ref_b):
    a, b = refs[ref_a][1], refs[ref_b][1]
    return 2 if a == b else 0 if a > b else 1


@pytest.fixture
def server():
    srv = FakeVLMServer(ServerState()).start()
    yield srv
    srv.stop()


@pytest.fixture(autouse=True)
def no_key(monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)


def annotate(run_dir, srv, *extra):
    return main(["annotate", str(run_dir), "--base-url", srv.base_url, "--model", "m", "--prompt", "robodesk",
                 "--no-progress", *extra])


def test_protocol_faults_are_retried_and_their_pairs_stay_pending_for_a_working_server(tmp_path, server):
    refs = make_run(tmp_path, episodes=2)
    server.state.faults = Faults(rate_protocol=0.5)
    assert annotate(tmp_path, server, "--pairs", "12", "--retries", "1", "--concurrency", "12") == 0
    pairs, requests = rows(tmp_path)
    faulty = [p for p in pairs if p[4] == "pending"]
    assert faulty and len(faulty) < len(pairs)  # the others were answered
    errors = [r[4] for r in requests if r[4] is not None]
    assert len(errors) == len(faulty) and all(r[3] == 2 for r in requests if r[4])  # retried once each
    assert any("empty 'choices'" in e for e in errors) or any("no message content" in e for e in errors) \
        or any("not a chat completion" in e for e in errors)
    server.state.faults = Faults()
    assert annotate(tmp_path, server, "--pairs", "12", "--retries", "1") == 0
    pairs, _ = rows(tmp_path)
    assert all(p[4] == "done" and p[5] == expected(refs, p[1], p[2]) for p in pairs)


def test_a_server_that_only_sends_protocol_faults_leaves_no_label_store_and_a_rerun_labels_everything(
        tmp_path, server, capsys):
    make_run(tmp_path, episodes=2)
    server.state.mode = "protocol-fault"
    assert annotate(tmp_path, server, "--pairs", "6", "--retries", "1", "--concurrency", "6") == 0
    out = capsys.readouterr().out
    assert "6 failed" in out and "label store was removed" in out
    assert not label_store_path(tmp_path, "openai").parent.exists()
    server.state.mode = "good"
    assert annotate(tmp_path, server, "--pairs", "6") == 0
    assert all(p[4] == "done" for p in rows(tmp_path)[0])


def test_a_huge_reply_is_stored_cut_with_its_length_noted(tmp_path, server):
    make_run(tmp_path, episodes=2)
    server.state.mode, server.state.huge_chars = "huge", 300_000
    assert annotate(tmp_path, server, "--pairs", "4") == 0
    pairs, requests = rows(tmp_path)
    assert all(p[4] == "done" for p in pairs)  # the answer on its last line was read from the whole reply
    assert all(len(r[2]) < RAW_CAP + 60 and "300,000 characters in all" in r[2] for r in requests)
    assert label_store_path(tmp_path, "openai").stat().st_size < 300_000


def test_a_chatty_model_stops_the_job_with_one_line_and_its_pairs_are_asked_again(tmp_path, server, capsys):
    refs = make_run(tmp_path, episodes=4)
    server.state.mode = "chatty"
    assert annotate(tmp_path, server, "--pairs", "40", "--concurrency", "4") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "give no answer" in err and CHATTY[:40] in err and "one digit: 0 (the first image)" in err
    asked = len(server.state.log)
    assert asked < 30  # it stopped early, not after paying for all 40
    pairs, _ = rows(tmp_path)
    assert all(p[4] == "pending" for p in pairs)  # re-askable
    server.state.mode = "good"
    assert annotate(tmp_path, server, "--pairs", "40") == 0
    pairs, _ = rows(tmp_path)
    assert all(p[4] == "done" and p[5] == expected(refs, p[1], p[2]) for p in pairs)
    assert len(server.state.log) - asked == 40  # each pair asked once more, none twice


def test_reask_unparseable_pays_only_for_those_and_report_shows_one(tmp_path, server, capsys):
    make_run(tmp_path, episodes=4)
    server.state.faults = Faults(rate_malformed=0.25)  # below the stop: those pairs end invalid
    assert annotate(tmp_path, server, "--pairs", "30") == 0
    pairs, _ = rows(tmp_path)
    invalid = {p[0] for p in pairs if p[4] == "invalid"}
    assert invalid
    capsys.readouterr()
    assert main(["annotate", str(tmp_path), "--report"]) == 0
    report = capsys.readouterr().out
    assert "unparseable replies:" in report and "Hmm, image 1 vs image 2" in report
    server.state.faults = Faults()
    asked = len(server.state.log)
    assert annotate(tmp_path, server, "--pairs", "30", "--reask-unparseable") == 0
    assert len(server.state.log) - asked == len(invalid)
    assert all(p[4] == "done" for p in rows(tmp_path)[0])


def test_distill_says_how_many_pairs_are_invalid_and_why(tmp_path, server, capsys):
    make_run(tmp_path, episodes=2)
    server.state.mode = "chatty"
    assert annotate(tmp_path, server, "--pairs", "3") == 0  # too few replies to stop on
    capsys.readouterr()
    assert main(["distill", str(tmp_path), "--epochs", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "3 invalid (3 with a reply that did not parse, 0 where the views disagreed)" in err
    assert "--reask-unparseable" in err


def test_a_base_url_without_http_fails_at_once(tmp_path, capsys):
    make_run(tmp_path, episodes=2)
    start = time.monotonic()
    assert main(["annotate", str(tmp_path), "--base-url", "localhost:8000/v1", "--prompt", "robodesk",
                 "--pairs", "4", "--no-progress"]) == 2
    assert time.monotonic() - start < 5
    err = capsys.readouterr().err
    assert "is not an http(s) URL" in err and "http://localhost:8000/v1" in err
    assert not label_store_path(tmp_path, "openai").exists()


def test_while_the_server_refuses_connections_the_progress_line_says_it_retries(tmp_path, monkeypatch, capsys):
    make_run(tmp_path, episodes=2)
    monkeypatch.setenv("SENSEI_PROGRESS_EVERY", "0.2")  # stdout is no terminal here: plain lines
    srv = FakeVLMServer(ServerState(), refuse_s=2.0).start()
    try:
        assert main(["annotate", str(tmp_path), "--base-url", srv.base_url, "--prompt", "robodesk",
                     "--pairs", "3", "--retries", "5", "--concurrency", "1"]) == 0
    finally:
        srv.stop()
    out = capsys.readouterr().out
    assert "retrying: cannot reach" in out and "connection refused" in out and "retry 1 of 5" in out
    assert "annotate: " in out and "/3 (" in out
    assert all(p[4] == "done" for p in rows(tmp_path)[0])


def test_an_unset_key_variable_is_named_and_keyless_servers_are_an_explicit_choice(tmp_path, server, capsys,
                                                                                    monkeypatch):
    make_run(tmp_path, episodes=2)
    monkeypatch.delenv("MY_VLM_KEY", raising=False)
    assert annotate(tmp_path, server, "--pairs", "3", "--api-key-env", "MY_VLM_KEY") == 2
    err = capsys.readouterr().err
    assert "MY_VLM_KEY is not set" in err and "--api-key-env none" in err and len(err.strip().splitlines()) == 1
    assert server.state.log == []
    assert annotate(tmp_path, server, "--pairs", "3", "--api-key-env", "none") == 0
    assert len(server.state.log) == 3


def test_a_job_whose_first_request_failed_leaves_no_label_store_and_distill_says_annotate(
        tmp_path, server, capsys, monkeypatch):
    make_run(tmp_path, episodes=2)
    monkeypatch.setenv("OPENAI_API_KEY", "reject-me")
    for _ in range(2):
        assert annotate(tmp_path, server, "--pairs", "3") == 2
    assert not (tmp_path / "annotations" / "openai").exists()
    capsys.readouterr()
    assert main(["distill", str(tmp_path), "--epochs", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "has no label store" in err and "sensei annotate" in err


def test_distill_takes_the_only_store_that_holds_labels(tmp_path, capsys):
    make_run(tmp_path, episodes=4)
    assert main(["annotate", str(tmp_path), "--annotator", "oracle", "--pairs", "3", "--job", "empty",
                 "--limit", "0", "--no-progress"]) == 0
    assert main(["annotate", str(tmp_path), "--annotator", "oracle", "--pairs", "40", "--no-progress"]) == 0
    assert main(["distill", str(tmp_path), "--epochs", "1", "--no-progress", "--set", "distill.channels_max=8",
                 "--set", "distill.batch_size=8"]) == 0
    assert (tmp_path / "motif").is_dir()


def test_the_oracle_refuses_an_env_without_privileged_state(tmp_path, capsys):
    make_run(tmp_path, episodes=2)
    assert main(["annotate", str(tmp_path), "--annotator", "oracle", "--pairs", "4", "--env", "gym:CartPole-v1",
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "privileged state" in err and "gym:CartPole-v1" in err and "--annotator openai" in err
    assert not label_store_path(tmp_path, "oracle").exists()


def test_an_answer_arriving_during_a_sigterm_stop_is_stored(tmp_path, server, monkeypatch, capsys):
    import sensei.labeling.job as job

    make_run(tmp_path, episodes=2)
    monkeypatch.setattr(job, "STOP_GRACE_S", 0.3)  # shorter than the reply takes
    server.state.mode, server.state.slow_s = "slow", 1.5

    def terminate_when_asked():
        deadline = time.monotonic() + 30
        while server.state.busy == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=terminate_when_asked, daemon=True).start()
    assert annotate(tmp_path, server, "--pairs", "3", "--concurrency", "1") == 143
    assert "stopping (SIGTERM)" in capsys.readouterr().err
    pairs, requests = rows(tmp_path)
    assert [p[4] for p in pairs].count("done") == 1 and len(requests) == 1  # paid once, stored
