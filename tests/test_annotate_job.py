"""Annotation jobs with the oracle and scripted annotators: labels, resume, limits, views, dry-run, report."""

import json
import sqlite3

import pytest

from fake_vlm_server import make_run
from sensei.cli import main
from sensei.data.chunks import StepRef, frame_at, load_chunk
from sensei.errors import ConfigError
from sensei.labeling.annotators import Annotator, Answer, Query, parse_models
from sensei.labeling.job import JobSettings, open_job, run_job
from sensei.labeling.pricing import estimate, image_tokens, load_prices
from sensei.labeling.prompts import load_prompt
from sensei.rundir import label_store_path


def labels(run_dir, job):
    db = sqlite3.connect(label_store_path(run_dir, job))
    rows = db.execute("SELECT id, ref_a, ref_b, status, label, swapped FROM pairs ORDER BY id").fetchall()
    requests = db.execute("SELECT pair_id, view, answer FROM requests ORDER BY id").fetchall()
    meta = dict(db.execute("SELECT key, value FROM meta"))
    db.close()
    return rows, requests, meta


def expected_label(score_a, score_b, margin=0.0):
    if abs(score_a - score_b) <= margin:
        return 2
    return 0 if score_a > score_b else 1


def test_oracle_job_through_the_cli_follows_the_label_store_contract(tmp_path, capsys):
    refs = make_run(tmp_path, episodes=4)
    assert main(["annotate", str(tmp_path), "--annotator", "oracle", "--pairs", "40", "--no-progress",
                 "--env", "minigrid:DoorKey-5x5"]) == 0
    rows, requests, meta = labels(tmp_path, "oracle")
    assert len(rows) == 40 and len(requests) == 40
    for _, ref_a, ref_b, status, label, _ in rows:
        assert status == "done" and label == expected_label(refs[ref_a][1], refs[ref_b][1])
    assert meta["run_dir"] == str(tmp_path.resolve()) and meta["train_view"] == "main"
    assert json.loads(meta["views"]) == ["main"] and meta["env"] == "minigrid:DoorKey-5x5"
    assert {"annotator", "model", "prompt", "prompt_version", "created"} <= set(meta)
    # What distillation does with the store.
    db = sqlite3.connect(label_store_path(tmp_path, "oracle"))
    (pair_id, ref_a, ref_b, label), *_ = db.execute(
        "SELECT id, ref_a, ref_b, label FROM pairs WHERE status = 'done' AND label IN (0, 1, 2)").fetchall()
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    step = StepRef.parse(ref_a)
    chunk = load_chunk(meta["run_dir"] + "/" + step.chunk)
    assert frame_at(chunk, step.index, meta["train_view"]).shape == (16, 16, 3)
    assert chunk["vector"][step.index].shape == (1,)

    capsys.readouterr()
    assert main(["annotate", str(tmp_path), "--annotator", "oracle", "--report"]) == 0
    report = capsys.readouterr().out
    assert "position bias: first image" in report and '"done": 40' in report


def test_resume_extends_and_never_resends(tmp_path):
    make_run(tmp_path, episodes=4)
    args = ["annotate", str(tmp_path), "--annotator", "oracle", "--no-progress"]
    assert main(args + ["--pairs", "20"]) == 0
    first_rows, _, _ = labels(tmp_path, "oracle")
    assert main(args + ["--pairs", "20"]) == 0  # nothing to do
    assert main(args + ["--pairs", "45"]) == 0
    rows, requests, _ = labels(tmp_path, "oracle")
    assert rows[:20] == first_rows and len(rows) == 45
    assert sorted(r[0] for r in requests) == [r[0] for r in rows]  # one request per pair, ever
    with pytest.raises(ConfigError, match="--job"):
        open_job(tmp_path, JobSettings(job="oracle", num_pairs=45, seed=1), OracleLike(), None)


class OracleLike(Annotator):
    name = "oracle"
    uses_prompt = False

    async def annotate(self, query):
        raise AssertionError("not used")


def test_limit_caps_requests_then_rerun_finishes(tmp_path, capsys):
    make_run(tmp_path, episodes=4)
    args = ["annotate", str(tmp_path), "--annotator", "oracle", "--no-progress", "--pairs", "30"]
    assert main(args + ["--limit", "7", "--concurrency", "3"]) == 0
    rows, requests, _ = labels(tmp_path, "oracle")
    assert len(requests) == 7 and sum(r[3] == "done" for r in rows) == 7
    assert "re-run" in capsys.readouterr().out
    assert main(args) == 0
    rows, requests, _ = labels(tmp_path, "oracle")
    assert len(requests) == 30 and all(r[3] == "done" for r in rows)


class TwoViewAnnotator(Annotator):
    """Oracle on the main view; on the left view it flips pairs with id % 3 == 0 and garbles id % 5 == 0."""

    name = "scripted"

    def __init__(self):
        self.seen = []

    async def annotate(self, query: Query) -> Answer:
        self.seen.append((query.pair_id, query.view))
        first, second = query.oracle_scores
        answer = expected_label(first, second)
        if query.view == "left" and query.pair_id % 3 == 0:
            answer = {0: 1, 1: 0, 2: 0}[answer]
        if query.view == "main" and query.pair_id % 5 == 0:
            return Answer(None, "no idea, really")
        return Answer(answer, str(answer))


def test_two_view_agreement_keeps_only_agreeing_pairs(tmp_path):
    refs = make_run(tmp_path, episodes=4, views=("main", "left"))
    annotator = TwoViewAnnotator()
    settings = JobSettings(job="two", num_pairs=30, views=("main", "left"), train_view="main", concurrency=4)
    store, added = open_job(tmp_path, settings, annotator, load_prompt("robodesk"))
    assert added == 30
    run_job(tmp_path, store, annotator, load_prompt("robodesk"), settings)
    report = store.report()
    store.close()
    rows, requests, meta = labels(tmp_path, "two")
    for pair_id, ref_a, ref_b, status, label, _ in rows:
        if pair_id % 5 == 0:
            assert status == "invalid" and label == 3
            assert (pair_id, "left") not in annotator.seen  # no second request after an unparseable one
        elif pair_id % 3 == 0:
            assert status == "invalid" and label == 3
        else:
            assert status == "done" and label == expected_label(refs[ref_a][1], refs[ref_b][1])
    raw = {r[0]: r for r in requests}
    assert all(raw[p][2] is None for p in raw if p % 5 == 0)
    assert json.loads(meta["views"]) == ["main", "left"]
    n_unparseable = sum(1 for r in rows if r[0] % 5 == 0)
    n_disagree = sum(1 for r in rows if r[0] % 5 and r[0] % 3 == 0)
    assert report["unparseable_pairs"] == n_unparseable and report["disagreeing_pairs"] == n_disagree
    assert report["view_agreement"] == pytest.approx((30 - n_unparseable - n_disagree) / (30 - n_unparseable))


def test_answers_are_canonicalised_with_the_recorded_order(tmp_path):
    make_run(tmp_path, episodes=4)

    class FirstAlways(Annotator):
        name = "first"

        async def annotate(self, query):
            return Answer(0, "0")

    settings = JobSettings(job="first", num_pairs=40)
    store, _ = open_job(tmp_path, settings, FirstAlways(), load_prompt("robodesk"))
    run_job(tmp_path, store, FirstAlways(), load_prompt("robodesk"), settings)
    report = store.report()
    store.close()
    rows, _, _ = labels(tmp_path, "first")
    assert all(label == (1 if swapped else 0) for *_, label, swapped in rows)
    assert report["first_share"] == 1.0 and report["labels"].get("1", 0) == sum(r[5] for r in rows)


def test_image_tokens_follow_openais_rules():
    assert image_tokens(80, 80, "low") == 85
    assert image_tokens(1024, 1024, "high") == 765  # scaled to 768 x 768: 4 tiles
    assert image_tokens(2048, 4096, "high") == 1105  # 768 x 1536: 6 tiles
    assert image_tokens(224, 224, "high") == 255  # one tile, never scaled up


def test_dry_run_estimates_and_sends_nothing(tmp_path, capsys):
    make_run(tmp_path, episodes=4)
    prices = tmp_path / "prices.yaml"
    prices.write_text("my-vlm: {input: 1000.0, output: 2000.0}\n")
    assert main(["annotate", str(tmp_path), "--pairs", "25", "--dry-run", "--prompt", "robodesk",
                 "--model", "my-vlm", "--prices", str(prices)]) == 0
    out = capsys.readouterr().out
    assert "25 pairs to label, 25 requests" in out and "estimated cost: $" in out
    assert not label_store_path(tmp_path, "openai").exists()
    one = estimate(25, {"main": "my-vlm"}, load_prompt("robodesk"), load_prices(str(prices)), "low", 16,
                   frame_size=(16, 16))
    two = estimate(25, {"main": "my-vlm", "left": "my-vlm"}, load_prompt("robodesk"), load_prices(str(prices)),
                   "low", 16, frame_size=(16, 16))
    assert two.requests == 2 * one.requests and two.cost == pytest.approx(2 * one.cost)
    assert one.cost == pytest.approx((one.prompt_tokens * 1000 + one.completion_tokens * 2000) / 1e6)
    assert f"${one.cost:.4f}" in out
    multi = estimate(25, {"main": "my-vlm"}, load_prompt("general"), load_prices(str(prices)), "low", 16)
    assert multi.prompt_tokens > one.prompt_tokens  # the context rides along with every pair
    assert main(["annotate", str(tmp_path), "--pairs", "25", "--dry-run", "--model", "unpriced"]) == 0
    assert "unknown" in capsys.readouterr().out


def test_cli_errors_say_what_to_do(tmp_path, capsys, monkeypatch):
    assert main(["annotate", str(tmp_path), "--annotator", "oracle"]) == 2
    assert "replay" in capsys.readouterr().err
    make_run(tmp_path, episodes=2)
    assert main(["annotate", str(tmp_path), "--report"]) == 2
    assert "no annotation job" in capsys.readouterr().err
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    assert main(["annotate", str(tmp_path), "--pairs", "2", "--no-progress"]) == 2
    assert "OPENAI_API_KEY" in capsys.readouterr().err


def test_each_view_asks_its_own_annotator(tmp_path):
    make_run(tmp_path, episodes=4, views=("right", "left"))

    class ViewOracle(Annotator):
        name = "scripted"

        def __init__(self, model):
            self._model, self.views = model, set()

        @property
        def model(self):
            return self._model

        async def annotate(self, query):
            self.views.add(query.view)
            return Answer(expected_label(*query.oracle_scores), "ok")

    right, left = ViewOracle("model-r"), ViewOracle("model-l")
    settings = JobSettings(job="per-view", num_pairs=10, views=("right", "left"), train_view="right")
    with pytest.raises(ConfigError, match=r"no entry for \['left'\]"):
        open_job(tmp_path, settings, {"right": right}, load_prompt("robodesk"))
    store, _ = open_job(tmp_path, settings, {"right": right, "left": left}, load_prompt("robodesk"))
    run_job(tmp_path, store, {"right": right, "left": left}, load_prompt("robodesk"), settings)
    assert store.counts()["done"] == 10 and store.models() == {"right": "model-r", "left": "model-l"}
    store.close()
    assert right.views == {"right"} and left.views == {"left"}


def test_model_text_names_one_model_or_one_per_view():
    assert parse_models("gpt-4o", ("right", "left")) == {"right": "gpt-4o", "left": "gpt-4o"}
    assert parse_models("left=gpt-4o, right=gpt-4-turbo", ("right", "left")) == {
        "right": "gpt-4-turbo", "left": "gpt-4o"}
    for bad in ("right=a,right=b", "right=", "right=a,left=b,up=c"):
        with pytest.raises(ConfigError, match="--model"):
            parse_models(bad, ("right", "left"))
