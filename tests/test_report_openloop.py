"""Open-loop world-model pictures, `sensei report` and `sensei eval` on a debug run trained for ~190 updates."""

import json

import numpy as np
import pytest
import torch

pytest.importorskip("minigrid")

from sensei.cli import main  # noqa: E402
from sensei.config import load_config  # noqa: E402
from sensei.envs.minigrid import INTERACTIONS  # noqa: E402
from sensei.eval import evaluate  # noqa: E402
from sensei.report.openloop import GAP, OpenLoop, openloop_from_run, strip, strip_columns  # noqa: E402
from sensei.run import TrainingRun  # noqa: E402
from sensei.trained import agent_from  # noqa: E402

ENV = "minigrid:DoorKey-5x5"


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """A world model trained for (300 - 64) * 64 / 64 = 236 updates on random DoorKey play.

    One torch thread: on a loaded machine two threads of this small model spin against each
    other (measured with load average ~10 on 2 cores: 186 updates took 514 s with two threads,
    36 s with one; these 236 took 75 s). Fewer updates lose the margin below: after 186 the
    context error was 0.64 of the shuffled control's, after 236 it is 0.27.
    """
    run_dir = tmp_path_factory.mktemp("openloop") / "run"
    cfg = load_config("debug", [f"env.id={ENV}", "env.max_steps=60", "behavior.name=random", "run.steps=300",
                                "run.progress=false", "agent.train_ratio=64", "agent.model_lr=1e-3",
                                "run.checkpoint_every=100", "run.report_every=200", "agent.threads=1"])
    threads = torch.get_num_threads()
    try:
        assert TrainingRun(cfg, run_dir).run()["updates"] == 236
    finally:
        torch.set_num_threads(threads)
    return run_dir


def test_strip_has_truth_prediction_and_error_rows_over_the_chosen_steps():
    rng = np.random.default_rng(0)
    truth = rng.integers(0, 256, (2, 50, 64, 64, 3), dtype=np.uint8)
    prediction = rng.integers(0, 256, (2, 50, 64, 64, 3), dtype=np.uint8)
    result = OpenLoop(truth, prediction, context=5)
    columns = strip_columns(50, 5)
    assert columns[:5] == [0, 1, 2, 3, 4] and columns[-1] == 49 and len(columns) == 14
    assert all(b > a for a, b in zip(columns, columns[1:]))
    image = strip(result, columns)
    tile = 64 + GAP
    assert image.shape == (6 * tile - GAP, 14 * tile - GAP, 3)
    # Sequence 1's prediction row, column 6 (step columns[6]) holds that predicted frame; the error row |diff|.
    assert np.array_equal(image[4 * tile:4 * tile + 64, 6 * tile:6 * tile + 64], prediction[1, columns[6]])
    diff = np.abs(truth[1, columns[6]].astype(int) - prediction[1, columns[6]].astype(int))
    assert np.array_equal(image[5 * tile:5 * tile + 64, 6 * tile:6 * tile + 64], diff)
    assert result.error.shape == (2, 50)


def test_predictions_follow_their_own_sequence_not_a_shuffled_one(trained_run):
    agent = agent_from(trained_run).agent
    result = openloop_from_run(agent, trained_run, count=6)
    assert result.truth.shape == result.prediction.shape == (6, 50, 64, 64, 3)
    assert strip(result).shape == (18 * (64 + GAP) - GAP, 14 * (64 + GAP) - GAP, 3)
    truth = result.truth.astype(np.float32) / 255.0
    prediction = result.prediction.astype(np.float32) / 255.0
    own = ((truth - prediction) ** 2).mean(axis=(2, 3, 4))  # (K, T)
    shuffled = ((np.roll(truth, 1, axis=0) - prediction) ** 2).mean(axis=(2, 3, 4))
    # Measured: the context error is 0.27 of the control's; the imagined steps, after so few
    # updates, are about as far from their own truth as from another sequence's (0.99).
    assert own[:, :5].mean() < 0.5 * shuffled[:, :5].mean()
    assert own.mean() < shuffled.mean()
    assert np.allclose(result.error, own, atol=1e-6)


def test_training_logs_the_strip_to_tensorboard(trained_run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(trained_run / "tb"), size_guidance={"images": 0})
    events.Reload()
    assert "openloop/strip" in events.Tags()["images"]
    assert [s.step for s in events.Scalars("openloop/mse_imagined")] == [200]


def test_sensei_report_embeds_openloop_and_coverage(trained_run, tmp_path):
    import imageio.v3 as iio

    assert main(["report", str(trained_run), "--out", str(tmp_path), "--sequences", "3"]) == 0
    text = (tmp_path / "report.md").read_text()
    for name in ("openloop-run/openloop.png", "openloop-run/openloop.gif", "coverage.png"):
        assert f"({name})" in text
        assert (tmp_path / name).stat().st_size > 5000
    assert iio.imread(tmp_path / "openloop-run" / "openloop.gif", index=None).shape[0] == 50
    summary = json.loads((tmp_path / "openloop-run" / "openloop.json").read_text())
    assert summary["sequences"] == 3 and len(summary["mse_per_step"]) == 50


def test_sensei_eval_writes_a_playable_video_and_its_json(trained_run, tmp_path):
    import imageio.v3 as iio

    assert main(["eval", str(trained_run), "--episodes", "2", "--video", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "eval.json").read_text())
    assert summary["policy"] == "task" and len(summary["episodes"]) == 2
    for record in summary["episodes"]:
        assert 1 <= record["length"] <= 60 and set(record["interactions"]) == set(INTERACTIONS)
        frames = iio.imread(tmp_path / record["video"], index=None)
        assert frames.shape[0] == record["length"] + 1  # the reset frame, then one per step
        assert frames.shape[-1] == 3 and frames.shape[2] >= 384 and frames.std() > 0
    assert summary["return_mean"] == pytest.approx(np.mean([r["return"] for r in summary["episodes"]]))


def test_eval_plots_r_dis_of_a_p2e_run(tmp_path):
    run_dir = tmp_path / "p2e"
    cfg = load_config("debug", [f"env.id={ENV}", "env.max_steps=20", "behavior.name=p2e", "run.steps=80",
                                "run.prefill=64", "agent.train_ratio=16", "run.progress=false", "agent.threads=1"])
    threads = torch.get_num_threads()
    try:
        TrainingRun(cfg, run_dir).run()
    finally:
        torch.set_num_threads(threads)
    before = torch.random.get_rng_state()
    summary = evaluate(run_dir, episodes=1, policy="explore", video=True)
    assert torch.equal(torch.random.get_rng_state(), before)  # the caller's torch stream is left as it was
    torch.manual_seed(123)  # another state of the global generator: the sampled episode is the same
    again = evaluate(run_dir, episodes=1, policy="explore", out_dir=tmp_path / "again")
    assert again["episodes"] == [{k: v for k, v in summary["episodes"][0].items() if k != "video"}]
    record = summary["episodes"][0]
    assert record["r_dis_mean"] is not None and record["r_dis_mean"] > 0
    assert (run_dir / "eval" / "explore" / record["video"]).exists()
    assert (run_dir / "eval" / "explore" / "eval.json").exists()
