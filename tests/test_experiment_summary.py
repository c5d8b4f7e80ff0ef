"""Trial summaries (`sensei experiment SPEC --summaries DIR`): small JSONs a report can be rebuilt from.

The steps of a tiny experiment (shared D_init -> oracle labels -> R_psi, then motif and random) run in order
through the runner's own step function (no Ray), then every finished trial gets a summary holding its
episodes, rates per 1000 steps, coverage and the seed's R_psi averaged over the frames the run visited.
"""

import json

import numpy as np
import pytest

pytest.importorskip("minigrid")
pytest.importorskip("ray")

from sensei.cli import main  # noqa: E402
from sensei.experiment.runner import run_step, task_done  # noqa: E402
from sensei.experiment.spec import load_spec, output_dir  # noqa: E402
from sensei.experiment.summary import (  # noqa: E402
    clock_seconds,
    interaction_rates,
    run_summary,
    second_half_means,
)
from sensei.experiment.tasks import build_tasks  # noqa: E402

SPEC = """\
envs: [minigrid:DoorKey-5x5]
methods: [motif, random]
seeds: [0]
steps: 120
presets: [debug]
overrides: [env.max_steps=30, run.prefill=40, agent.train_ratio=8, env.obs=symbolic]
collect_steps: 150
annotator: oracle
pairs: 60
distill_epochs: 1
cpus_per_trial: 1
out: ~/runs
"""


def test_rates_count_events_and_episodes_with_an_event_per_1000_steps():
    episodes = [{"interactions/picked_up": 2, "interactions/goal_reached": 0},
                {"interactions/picked_up": 0, "interactions/goal_reached": 1},
                {"interactions/picked_up": 1, "interactions/goal_reached": 0}]
    rates = interaction_rates(episodes, 500)
    assert rates["picked_up"] == {"events_per_1k": 6.0, "episodes_per_1k": 4.0}
    assert rates["goal_reached"] == {"events_per_1k": 2.0, "episodes_per_1k": 2.0}
    metrics = [{"env_steps": s, "train/x": float(s)} for s in (100, 200, 300, 400)] + [{"env_steps": 400}]
    assert second_half_means(metrics) == {"train/x": 350.0}


def test_clock_seconds_add_each_logged_interval_at_its_speed():
    metrics = [{"env_steps": 100, "updates": 0, "fps": 50.0},        # 2 s (prefill)
               {"env_steps": 300, "updates": 10, "fps": 20.0},       # 10 s
               {"env_steps": 300, "eval/return": 1.0},              # an eval record: no speed
               {"env_steps": 400, "updates": 15, "fps": 0.0},        # no speed: not counted
               {"env_steps": 500, "updates": 20, "fps": 25.0}]       # 4 s
    assert clock_seconds(metrics) == {"total": 16.0, "per_update": 0.8}
    assert clock_seconds([{"env_steps": 10}]) == {"total": None, "per_update": None}


def test_summaries_of_a_finished_experiment(tmp_path, monkeypatch):
    spec_path = tmp_path / "tiny.yaml"
    spec_path.write_text(SPEC)
    spec = load_spec(spec_path)
    monkeypatch.setenv("HOME", str(tmp_path))  # `out: ~/runs` lies inside the test's folder
    out = output_dir(spec, spec_path)
    assert out == tmp_path / "runs"
    tasks = build_tasks(spec, out)
    for task in tasks:
        for step in task.steps:
            run_step(step, threads=1)
    assert all(task_done(t) for t in tasks)

    dest = tmp_path / "summaries"
    assert main(["experiment", str(spec_path), "--summaries", str(dest)]) == 0
    files = sorted(p.relative_to(dest).as_posix() for p in dest.rglob("summary.json"))
    assert files == ["minigrid_DoorKey-5x5/base/explore/motif-s0/summary.json",
                     "minigrid_DoorKey-5x5/base/explore/random-s0/summary.json"]
    for name in ("config.yaml", "episodes.jsonl", "metrics.jsonl"):  # the folder reads like the run folder
        copied = (dest / files[0]).parent / name
        assert copied.read_text() == (out / "minigrid_DoorKey-5x5" / "base" / "explore" / "motif-s0" / name).read_text()
    motif = json.loads((dest / files[0]).read_text())
    random = json.loads((dest / files[1]).read_text())
    for summary in (motif, random):
        assert summary["counters"]["env_steps"] == 120 and summary["seed"] == 0
        assert summary["r_psi"]["frames"] >= 120 and np.isfinite(summary["r_psi"]["mean"])
        assert summary["coverage"] >= 1 and set(summary["rates"]) >= {"picked_up", "goal_reached"}
        assert summary["episodes"] >= 3  # 30-step episodes
        assert summary["clock_s"]["total"] > 0
    assert motif["method"] == "motif" and "train/wm/r_sem" in motif["train"]
    # The same R_psi scores both runs: scoring the motif run's folder directly gives the same mean.
    shared = next(t for t in tasks if t.kind == "shared").run_dir
    again = run_summary(next(t for t in tasks if t.method == "motif").run_dir, shared)
    assert again["r_psi"]["mean"] == pytest.approx(motif["r_psi"]["mean"])
    # Where the run spent its time: each oracle feature's mean over the visited steps, and per quarter.
    from sensei.data import reader
    from sensei.report.replay_io import counted_chunk_names

    run_dir = next(t for t in tasks if t.method == "motif").run_dir
    scores = [reader.read_chunk(run_dir, n, keys=("oracle_score",)).values["oracle_score"]
              for n in counted_chunk_names(run_dir)]
    assert motif["oracle"]["oracle_score"]["mean"] == pytest.approx(float(np.concatenate(scores).mean()))
    assert len(motif["oracle"]["oracle/carrying"]["quarters"]) == 4 and "oracle/agent_x" not in motif["oracle"]
    # The report rebuilt from the summary folders alone: the experiment's folder is not read.
    import shutil

    shutil.move(str(out), str(tmp_path / "moved-away"))
    assert main(["experiment", str(spec_path), "--report", "--from-summaries", str(dest)]) == 0
    report = (dest / "report" / "report.md").read_text()
    assert "Trials: 2 done" in report and "R_psi per step (std units)" in report
    rows = [line for line in report.splitlines() if line.startswith(("| motif | 1 |", "| random | 1 |"))]
    assert len(rows) >= 2 and any(f"{motif['r_psi']['mean_standardized']:.3g}" in line for line in rows)
    shutil.move(str(tmp_path / "moved-away"), str(out))
    # Up to date summaries are kept on a second call.
    stamp = (dest / files[0]).stat().st_mtime_ns
    assert main(["experiment", str(spec_path), "--summaries", str(dest)]) == 0
    assert (dest / files[0]).stat().st_mtime_ns == stamp
    # One written by an older sensei (another format) is written anew, with what the new format holds.
    old = {k: v for k, v in motif.items() if k != "oracle"} | {"format": "sensei.run-summary/1"}
    (dest / files[0]).write_text(json.dumps(old))
    assert main(["experiment", str(spec_path), "--summaries", str(dest)]) == 0
    assert json.loads((dest / files[0]).read_text())["oracle"] == motif["oracle"]
