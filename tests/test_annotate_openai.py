"""End to end through the real openai SDK against a local OpenAI-compatible server with injected faults."""

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from fake_vlm_server import FakeVLMServer, Faults, ServerState, make_run
from sensei.cli import main
from sensei.labeling.pricing import load_prices
from sensei.labeling.store import LabelStore
from sensei.rundir import label_store_path

SRC = Path(__file__).resolve().parents[1] / "src"


def presented_key(refs, ref_a, ref_b, swapped, view=0):
    """The (first uid, second uid, view) the server sees for a stored pair."""
    first, second = (ref_b, ref_a) if swapped else (ref_a, ref_b)
    return refs[first][0], refs[second][0], view


def read_pairs(run_dir, job):
    db = sqlite3.connect(label_store_path(run_dir, job))
    pairs = db.execute("SELECT id, ref_a, ref_b, swapped, status, label FROM pairs ORDER BY id").fetchall()
    requests = db.execute("SELECT pair_id, answer, raw, prompt_tokens, completion_tokens, attempts, error"
                          " FROM requests").fetchall()
    db.close()
    return pairs, requests


@pytest.fixture
def server():
    srv = FakeVLMServer(ServerState(faults=Faults(rate_429=0.15, rate_500=0.15, rate_slow=0.1,
                                                  rate_malformed=0.1, slow_s=1.0))).start()
    yield srv
    srv.stop()


def test_faulty_server_every_pair_labelled_or_invalid_and_nothing_resent(tmp_path, server, monkeypatch, capsys):
    monkeypatch.setenv("FAKE_VLM_KEY", "sk-test-secret-123")
    refs = make_run(tmp_path, episodes=4)
    args = ["annotate", str(tmp_path), "--base-url", server.base_url, "--model", "gpt-4o-mini",
            "--api-key-env", "FAKE_VLM_KEY", "--prompt", "robodesk", "--pairs", "60", "--timeout", "0.4",
            "--retries", "3", "--concurrency", "16", "--no-progress"]
    assert main(args) == 0
    pairs, requests = read_pairs(tmp_path, "openai")
    faults = server.state.faults
    assert len(pairs) == 60
    for _pair_id, ref_a, ref_b, swapped, status, label in pairs:
        key = presented_key(refs, ref_a, ref_b, swapped)
        if faults.kind(key) == "malformed":
            assert status == "invalid" and label == 3
        else:
            score_a, score_b = refs[ref_a][1], refs[ref_b][1]
            assert status == "done"
            assert label == (2 if score_a == score_b else 0 if score_a > score_b else 1)
    # One answered request per pair; the injected faults were retried and counted.
    assert sorted(r[0] for r in requests) == [p[0] for p in pairs]
    transient = [p for p in pairs if faults.kind(presented_key(refs, p[1], p[2], p[3])) in ("429", "500", "slow")]
    assert transient
    attempts = {r[0]: r[5] for r in requests}
    assert all(attempts[p[0]] == 2 for p in transient)
    assert all(r[3] > 0 and r[4] == 1 for r in requests)  # token usage from the server
    assert all(r[2] for r in requests if r[1] is None)  # unparseable replies keep their raw text
    server.state.wait_idle()  # a slow reply the client gave up on is logged when its handler ends
    answered = Counter(server.state.answered_keys())
    # Only a slow reply (the client timed out first) may be answered twice.
    assert all(n == 1 for key, n in answered.items() if faults.kind(key) != "slow")

    sent_before = len(server.state.log)
    assert main(args) == 0  # a re-run sends nothing: every pair is closed
    assert len(server.state.log) == sent_before

    capsys.readouterr()
    assert main(["annotate", str(tmp_path), "--job", "openai", "--report"]) == 0
    report = capsys.readouterr().out
    assert f"{sum(r[5] - 1 for r in requests)} retries" in report
    assert "position bias" in report and "cost $" in report
    db_text = label_store_path(tmp_path, "openai").read_bytes()
    assert b"sk-test-secret-123" not in db_text  # the key is never stored


def test_multi_turn_context_is_generated_once(tmp_path, server):
    refs = make_run(tmp_path, episodes=4)
    args = ["annotate", str(tmp_path), "--base-url", server.base_url, "--model", "local-vlm", "--prompt",
            "pokemon", "--pairs", "10", "--no-progress", "--job", "poke"]
    server.state.faults = Faults()
    assert main(args) == 0
    context_requests = [r for r in server.state.log if r["key"] == (-1, -1, -1)]
    assert len(context_requests) == 5  # the paper's five generated answers
    assert main(args + ["--pairs", "15"]) == 0
    assert len([r for r in server.state.log if r["key"] == (-1, -1, -1)]) == 5
    pairs, requests = read_pairs(tmp_path, "poke")
    assert len(pairs) == len(requests) == 15
    for _, ref_a, ref_b, _, status, _ in pairs:
        # Binary prompt: the server's "2" for a tie is not an allowed answer.
        assert status == ("invalid" if refs[ref_a][1] == refs[ref_b][1] else "done")
    db = sqlite3.connect(label_store_path(tmp_path, "poke"))
    assert "context" in dict(db.execute("SELECT key, value FROM meta"))


def test_spent_retries_leave_the_pair_pending_for_a_rerun(tmp_path, monkeypatch):
    refs = make_run(tmp_path, episodes=4)
    srv = FakeVLMServer(ServerState(faults=Faults(rate_500=0.5))).start()
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    try:
        args = ["annotate", str(tmp_path), "--base-url", srv.base_url, "--model", "m", "--prompt", "robodesk",
                "--pairs", "20", "--retries", "0", "--no-progress"]
        assert main(args) == 0
        pairs, requests = read_pairs(tmp_path, "openai")
        failing = {p[0] for p in pairs if srv.state.faults.kind(presented_key(refs, p[1], p[2], p[3])) == "500"}
        assert failing and {p[0] for p in pairs if p[4] == "pending"} == failing
        assert all(r[6] == "HTTP 500" and r[1] is None for r in requests if r[0] in failing)
        assert main(args) == 0  # the server's second attempt for a key succeeds
        pairs, _ = read_pairs(tmp_path, "openai")
        assert all(p[4] == "done" for p in pairs)
    finally:
        srv.stop()


def test_a_rejected_key_stops_the_job_with_the_servers_message(tmp_path, server, monkeypatch, capsys):
    make_run(tmp_path, episodes=2)
    monkeypatch.setenv("OPENAI_API_KEY", "reject-me")
    assert main(["annotate", str(tmp_path), "--base-url", server.base_url, "--pairs", "5", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "HTTP 401" in err and "Incorrect API key" in err and "reject-me" not in err


def test_rate_limit_spaces_requests():
    import asyncio

    from sensei.labeling.openai_annotator import RateLimiter

    async def five_waits():
        limiter = RateLimiter(20.0)
        start = time.monotonic()
        for _ in range(5):
            await limiter.wait()
        return time.monotonic() - start

    assert 0.19 <= asyncio.run(five_waits()) < 1.0


def test_kill_9_loses_no_label_and_resends_no_completed_pair(tmp_path):
    refs = make_run(tmp_path, episodes=8)
    srv = FakeVLMServer(ServerState(latency=0.05)).start()
    try:
        cmd = [sys.executable, "-m", "sensei.cli", "annotate", str(tmp_path), "--base-url", srv.base_url,
               "--model", "m", "--prompt", "robodesk", "--pairs", "150", "--concurrency", "4", "--no-progress"]
        env = {**os.environ, "PYTHONPATH": str(SRC), "OPENAI_API_KEY": ""}
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        path = label_store_path(tmp_path, "openai")
        deadline = time.time() + 60
        done = 0
        while done < 30 and time.time() < deadline and proc.poll() is None:
            time.sleep(0.1)
            if path.exists():
                try:
                    db = sqlite3.connect(path, timeout=1)
                    done = db.execute("SELECT COUNT(*) FROM pairs WHERE status = 'done'").fetchone()[0]
                    db.close()
                except sqlite3.OperationalError:
                    pass
        assert proc.poll() is None, proc.stderr.read().decode()
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        log_at_kill = len(srv.state.log)
        before, _ = read_pairs(tmp_path, "openai")
        labelled = {p[0]: p for p in before if p[4] != "pending"}
        assert 30 <= len(labelled) < 150

        result = subprocess.run(cmd, env=env, capture_output=True, timeout=120)
        assert result.returncode == 0, result.stderr.decode()
        after, _ = read_pairs(tmp_path, "openai")
        assert all(p[4] == "done" for p in after) and len(after) == 150
        assert {p[0]: p for p in after if p[0] in labelled} == labelled  # no label lost or changed
        resent = Counter(tuple(r["key"]) for r in srv.state.log[log_at_kill:])
        for _pair_id, ref_a, ref_b, swapped, *_ in labelled.values():
            assert presented_key(refs, ref_a, ref_b, swapped) not in resent
        # Only the requests in flight at the kill were asked twice.
        all_keys = Counter(tuple(r["key"]) for r in srv.state.log)
        assert sum(n - 1 for n in all_keys.values()) <= 4
    finally:
        srv.stop()


def test_two_views_with_one_model_each_are_recorded_and_costed_per_model(tmp_path, monkeypatch, capsys):
    refs = make_run(tmp_path, episodes=4, views=("right", "left"))
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    srv = FakeVLMServer(ServerState()).start()
    try:
        args = ["annotate", str(tmp_path), "--base-url", srv.base_url, "--prompt", "robodesk", "--pairs", "12",
                "--views", "right,left", "--no-progress", "--job", "two"]
        assert main([*args, "--model", "right=gpt-4-turbo", "--dry-run"]) == 2
        assert "no entry for ['left']" in capsys.readouterr().err
        assert main([*args, "--model", "right=gpt-4-turbo,left=gpt-4o", "--dry-run"]) == 0
        dry = capsys.readouterr().out
        assert "24 requests" in dry and "gpt-4-turbo $" in dry and "gpt-4o $" in dry
        assert main([*args, "--model", "right=gpt-4-turbo,left=gpt-4o"]) == 0
        # The server sees each camera's request from its own model (view 0 = right, 1 = left).
        assert srv.state.log and all(r["model"] == ("gpt-4-turbo", "gpt-4o")[r["key"][2]] for r in srv.state.log)
        assert {r["key"][2] for r in srv.state.log} == {0, 1}
        store = LabelStore(label_store_path(tmp_path, "two"), readonly=True)
        meta, report, done = store.meta(), store.report(), store.done_pairs()
        store.close()
        assert json.loads(meta["models"]) == {"right": "gpt-4-turbo", "left": "gpt-4o"}
        assert meta["model"] == "right=gpt-4-turbo,left=gpt-4o"
        assert len(done) == sum(p[4] == "done" for p in read_pairs(tmp_path, "two")[0]) > 0
        prices = load_prices()
        db = sqlite3.connect(label_store_path(tmp_path, "two"))
        per_view = dict(db.execute("SELECT view, SUM(cost) FROM requests GROUP BY view").fetchall())
        tokens = db.execute("SELECT view, prompt_tokens, completion_tokens, cost FROM requests").fetchall()
        db.close()
        for view, prompt_tokens, completion_tokens, cost in tokens:
            model = {"right": "gpt-4-turbo", "left": "gpt-4o"}[view]
            assert cost == pytest.approx(prices.cost(model, prompt_tokens, completion_tokens))
        by_model = report["by_model"]
        assert by_model["gpt-4-turbo"]["cost"] == pytest.approx(per_view["right"])
        assert by_model["gpt-4o"]["cost"] == pytest.approx(per_view["left"])
        assert by_model["gpt-4-turbo"]["cost"] > by_model["gpt-4o"]["cost"] > 0  # turbo is the pricier one
        assert sum(row["requests"] for row in by_model.values()) == report["requests"]
        for _pair_id, ref_a, ref_b, label in done:  # both cameras agreed with the oracle
            score_a, score_b = refs[ref_a][1], refs[ref_b][1]
            assert label == (2 if score_a == score_b else 0 if score_a > score_b else 1)

        capsys.readouterr()
        assert main(["annotate", str(tmp_path), "--job", "two", "--report"]) == 0
        out = capsys.readouterr().out
        assert f"gpt-4-turbo ${by_model['gpt-4-turbo']['cost']:.4f}" in out and "cost by model" in out
        assert main([*args, "--model", "gpt-4o"]) == 2  # resuming with other models is refused
        assert "--job" in capsys.readouterr().err
        assert main([*args, "--job", "one", "--model", "gpt-4o"]) == 0  # a plain model serves every view
        store = LabelStore(label_store_path(tmp_path, "one"), readonly=True)
        assert store.models() == {"right": "gpt-4o", "left": "gpt-4o"}
        store.close()
        assert srv.errors == []  # the fake server keeps handler exceptions instead of printing them
    finally:
        srv.stop()
