"""`sensei experiment`: the spec, the trial graph, the report's numbers and plots, and Ray runs with kill -9
and failures."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("ray")
pytest.importorskip("rliable")

from kill_helpers import SUBPROCESS_ENV  # noqa: E402
from sensei.config import from_dict  # noqa: E402
from sensei.errors import ConfigError, SenseiError  # noqa: E402
from sensei.experiment.report import write_experiment_report  # noqa: E402
from sensei.experiment.spec import load_spec  # noqa: E402
from sensei.experiment.tasks import build_tasks, waves  # noqa: E402


def _write(path, text):
    path.write_text(text)
    return path


def test_spec_errors_name_the_fix(tmp_path):
    with pytest.raises(ConfigError, match="did you mean 'seeds'"):
        load_spec(_write(tmp_path / "a.yaml", "envs: [minigrid:Empty-5x5]\nmethods: [p2e]\nsteps: 10\nsedes: [1]\n"))
    with pytest.raises(ConfigError, match="did you mean 'sensei'"):
        load_spec(_write(tmp_path / "b.yaml", "envs: [minigrid:Empty-5x5]\nmethods: [sensai]\nsteps: 10\n"))
    with pytest.raises(ConfigError, match="missing steps"):
        load_spec(_write(tmp_path / "c.yaml", "envs: [minigrid:Empty-5x5]\nmethods: [p2e]\n"))
    with pytest.raises(ConfigError, match="steps must be an integer"):
        load_spec(_write(tmp_path / "d.yaml", "envs: [minigrid:Empty-5x5]\nmethods: [p2e]\nsteps: lots\n"))


def test_shared_stages_once_per_env_and_seed_and_the_waves(tmp_path):
    spec = load_spec(_write(tmp_path / "s.yaml", (
        "envs: [minigrid:Empty-5x5]\nmethods: [sensei, p2e, ppo]\nseeds: [0, 1]\nsteps: 100\nfinetune_steps: 50\n"
        "variants: {base: [], q8: [behavior.quantile=0.8]}\ncpus_per_trial: 2\n")))
    tasks = build_tasks(spec, tmp_path / "out")
    by_id = {t.id: t for t in tasks}
    shared = [t for t in tasks if t.kind == "shared"]
    assert [t.seed for t in shared] == [0, 1]
    assert [s.name for s in shared[0].steps] == ["collect", "annotate", "distill"]
    sensei = by_id["minigrid:Empty-5x5/q8/explore/sensei-s1"]
    assert sensei.deps == ("minigrid:Empty-5x5/shared-s1",)
    step = sensei.steps[0]
    assert (step.phase, step.kwargs["behavior"]) == ("explore", "sensei")
    assert step.kwargs["motif"] == str(shared[1].run_dir)
    cfg = from_dict(step.kwargs["cfg"])
    assert cfg.behavior.quantile == 0.8 and cfg.agent.threads == 2
    assert (cfg.env.id, cfg.run.seed, cfg.env.seed, cfg.run.progress) == ("minigrid:Empty-5x5", 1, 1, False)
    assert json.loads(json.dumps(step.data())) == step.data()  # what the worker receives
    assert not by_id["minigrid:Empty-5x5/base/explore/p2e-s0"].deps
    finetunes = {t.method for t in tasks if t.kind == "finetune"}
    assert finetunes == {"sensei", "p2e", "scratch"}  # ppo has no world model to finetune from
    assert by_id["minigrid:Empty-5x5/base/finetune/p2e-s0"].deps == ("minigrid:Empty-5x5/base/explore/p2e-s0",)
    grouped = waves(tasks)
    assert [{(t.kind, t.method) for t in w} for w in grouped] == [
        {("shared", "shared"), ("explore", "p2e"), ("explore", "ppo")},
        {("explore", "sensei"), ("finetune", "p2e")},  # p2e's finetuning need not wait for R_psi
        {("finetune", "sensei"), ("finetune", "scratch")}]  # scratch is configured like the first method
    assert len(tasks) == 2 + 2 * 2 * 3 + 2 * 2 * 3


def test_stage_settings_are_config_keys_checked_before_any_work(tmp_path):
    head = "envs: [minigrid:Empty-5x5]\nmethods: [sensei]\nsteps: 10\nseeds: [3]\n"
    spec = load_spec(_write(tmp_path / "a.yaml", head + "annotate: {model: gpt-4-turbo, views: [main]}\n"
                                                        "distill: {lr: 0.0003}\ndistill_epochs: 2\n"))
    annotate, distill = build_tasks(spec, tmp_path / "out")[0].steps[1:]
    assert annotate.kwargs["overrides"] == {"annotate.model": "gpt-4-turbo", "annotate.views": ["main"],
                                            "annotate.seed": 3}
    assert annotate.kwargs["progress"] is False and distill.kwargs["epochs"] == 2
    assert distill.kwargs["overrides"] == {"distill.lr": 0.0003, "distill.seed": 3}
    import inspect

    from sensei import phases

    for step in (annotate, distill):  # the phases take exactly these keywords (a TypeError once went unseen)
        inspect.signature(getattr(phases, step.phase)).bind(**step.kwargs)
    with pytest.raises(ConfigError, match="annotate_args .* is gone.*annotate: {model: gpt-4o}"):
        load_spec(_write(tmp_path / "b.yaml", head + "annotate_args: [--model, gpt-4o]\n"))
    with pytest.raises(ConfigError, match="unknown config key 'annotate.modle'; did you mean 'annotate.model'"):
        load_spec(_write(tmp_path / "c.yaml", head + "annotate: {modle: gpt-4o}\n"))
    with pytest.raises(ConfigError, match="use the spec's 'pairs'"):
        load_spec(_write(tmp_path / "d.yaml", head + "annotate: {pairs: 5}\n"))
    with pytest.raises(ConfigError, match="distill maps distill"):
        load_spec(_write(tmp_path / "e.yaml", head + "distill: [--lr, '0.1']\n"))


def test_a_finished_step_is_recognised_by_its_data(tmp_path):
    from sensei.experiment.runner import run_step, step_done

    spec = load_spec(_write(tmp_path / "s.yaml", "envs: [minigrid:Empty-5x5]\nmethods: [p2e]\nsteps: 10\n"
                                                 "finetune_steps: 5\n"))
    step = build_tasks(spec, tmp_path / "out")[1].steps[0]
    assert step.phase == "finetune" and not step_done(step)
    with pytest.raises(SenseiError, match=r"finetune failed \(exit 2\): sensei: error: .* is not a run folder"):
        run_step(step, threads=1)  # the worker ran the phase, which found no explored run
    assert not step_done(step)
    from sensei.utils import atomic_write_text

    atomic_write_text(step.folder / "experiment-finetune.json", json.dumps({"step": step.data()}))
    assert step_done(step)
    spec.finetune_steps = 6
    assert not step_done(build_tasks(spec, tmp_path / "out")[1].steps[0])  # changed call: runs again


def _episodes(run_dir, counts, returns, steps_per_episode=100):
    run_dir.mkdir(parents=True)
    lines = []
    for k, (count, ret) in enumerate(zip(counts, returns)):
        lines.append(json.dumps({"env_steps": (k + 1) * steps_per_episode, "episode": k + 1, "length": 100,
                                 "return": ret, "terminated": ret > 0.55, "interactions/picked_up": count,
                                 "interactions/door_opened": 0}))
    (run_dir / "episodes.jsonl").write_text("\n".join(lines) + "\n")


def _row(kind, method, seed, run_dir):
    return {"id": f"e/base/{kind}/{method}-s{seed}", "kind": kind, "env": "minigrid:DoorKey-5x5", "variant": "base",
            "method": method, "seed": seed, "status": "done", "env_steps": 1000, "attempts": 1, "error": None,
            "run_dir": str(run_dir)}


def test_report_numbers_intervals_and_plots(tmp_path):
    import matplotlib.image

    rows = []
    for seed, (a, b) in enumerate([(10, 1), (12, 2), (14, 3)]):  # final picked_up totals per seed
        for method, total in (("sensei", a), ("p2e", b)):
            run = tmp_path / "explore" / f"{method}-s{seed}"
            _episodes(run, [total // 2, total - total // 2], [0.0, 1.0 if method == "sensei" else 0.0])
            rows.append(_row("explore", method, seed, run))
        for method, slope in (("sensei", 0.1), ("scratch", 0.0)):
            run = tmp_path / "finetune" / f"{method}-s{seed}"
            _episodes(run, [0] * 10, [slope * k for k in range(10)])
            rows.append(_row("finetune", method, seed, run))
    rows.append({**_row("explore", "rnd", 0, tmp_path / "missing"), "status": "failed", "error": "boom: exit 2"})
    summary = {"counts": {"done": 12, "failed": 1, "blocked": 0}, "tasks": rows}
    report = write_experiment_report(summary, tmp_path).read_text()

    assert "| e/base/explore/rnd-s0 | failed | boom: exit 2 |" in report
    sensei_row = next(line for line in report.splitlines() if line.startswith("| sensei | 3 |"))
    cells = [c.strip() for c in sensei_row.split("|")[1:-1]]
    assert cells[2] == "0.0 [0.0, 0.0]"  # door_opened
    mean, low, high = (float(x) for x in cells[3].replace("[", "").replace("]", "").replace(",", "").split())
    assert mean == 12.0 and 10.0 <= low < 12.0 < high <= 14.0  # bootstrap CI of [10, 12, 14]
    assert "| p2e | 0.50 [0.50, 0.50] | 1.00 [1.00, 1.00] |" in report  # P(sensei > p2e); ties count half
    # finetuning: the last 5 episodes' mean return (0.5..0.9 -> 0.7), their success share (returns 0.6..0.9
    # terminated: 4 of 5) and the successes over all episodes (4 per seed)
    assert "| sensei | 3 | 0.7 [0.7, 0.7] | 0.80 [0.80, 0.80] | 12 of 30 |" in report
    assert "| scratch | 3 | 0.0 [0.0, 0.0] | 0.00 [0.00, 0.00] | 0 of 30 |" in report
    out = tmp_path / "report"
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == [f"{kind}_minigrid_DoorKey-5x5_base.png" for kind in
                     ("final_counts", "finetune", "finetune_success", "interactions", "task_return")]
    for name in names:
        assert f"]({name})" in report
        image = matplotlib.image.imread(out / name)[..., :3]
        blue = np.all(np.abs(image - np.array([0.12, 0.47, 0.71])) < 0.06, axis=-1).sum()
        orange = np.all(np.abs(image - np.array([1.0, 0.5, 0.05])) < 0.08, axis=-1).sum()
        assert blue > 100 and orange > 100, name  # both methods are drawn (matplotlib's C0 and C1)


DEBUG_SPEC = """envs: [minigrid:DoorKey-5x5]
methods: [p2e, ppo]
seeds: [0, 1]
steps: 256
presets: [debug]
overrides: [env.max_steps=40, run.prefill=64, agent.train_ratio=8, run.log_every=64, run.checkpoint_every=64,
            baseline.n_steps=32, baseline.batch_size=32]
"""


def _experiment(spec_path, *extra, timeout=600):
    return subprocess.run([sys.executable, "-m", "sensei.cli", "experiment", str(spec_path), "--num-cpus", "2", *extra],
                          env=SUBPROCESS_ENV, capture_output=True, text=True, timeout=timeout)


def _stable(summary):
    return [{k: row[k] for k in ("id", "status", "env_steps", "error")} for row in summary["tasks"]]


@pytest.mark.slow
def test_debug_experiment_killed_mid_run_resumes_to_the_same_summary(tmp_path):
    spec = _write(tmp_path / "debug.yaml", DEBUG_SPEC)
    out = tmp_path / "debug"
    proc = subprocess.Popen([sys.executable, "-m", "sensei.cli", "experiment", str(spec), "--num-cpus", "2"],
                            env=SUBPROCESS_ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    runs = out / "minigrid_DoorKey-5x5" / "base" / "explore"
    deadline = time.time() + 400
    try:
        while time.time() < deadline:  # kill once some trial has checkpointed but not every one finished
            started = list(runs.glob("*/checkpoints/latest.pt"))
            finished = list(runs.glob("*/experiment-explore.json"))
            if started and len(finished) < 4 and any(not (p.parent.parent / "experiment-explore.json").exists()
                                                     for p in started):
                break
            time.sleep(0.5)
        else:
            pytest.fail("no trial checkpointed in time")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and the local Ray it started
        proc.wait()
    assert len(list(runs.glob("*/experiment-explore.json"))) < 4

    resumed = _experiment(spec)
    assert resumed.returncode == 0, resumed.stdout[-3000:] + resumed.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"] == {"done": 4, "failed": 0, "blocked": 0, "pending": 0}
    assert [(r["method"], r["seed"], r["env_steps"]) for r in summary["tasks"]] == [
        ("p2e", 0, 256), ("ppo", 0, 256), ("p2e", 1, 256), ("ppo", 1, 256)]
    logs = "".join(p.read_text() for p in runs.glob("*/experiment-explore.log"))
    assert "resumed " in logs  # a trial killed mid-run continued from its checkpoint

    again = _experiment(spec)
    assert again.returncode == 0 and "wave 1: 0 trial(s) to run, 4 finished" in again.stdout
    assert _stable(json.loads((out / "summary.json").read_text())) == _stable(summary)
    report = (out / "report" / "report.md").read_text()
    assert "Trials: 4 done, 0 failed, 0 blocked." in report
    assert any(line.startswith("| p2e | 2 | ") for line in report.splitlines())
    assert any(line.startswith("| ppo | 2 | ") for line in report.splitlines())
    assert {p.name for p in (out / "report").glob("*.png")} >= {
        "interactions_minigrid_DoorKey-5x5_base.png", "task_return_minigrid_DoorKey-5x5_base.png"}


@pytest.mark.slow
def test_an_interrupt_of_the_experiment_alone_reaches_its_workers_which_checkpoint_and_exit(tmp_path):
    """`kill -INT` of the experiment process (not its group, as a terminal's Ctrl-C would) stops the running
    trials too: before, the experiment said "interrupted" and waited for them to run to their end."""
    spec = _write(tmp_path / "long.yaml", DEBUG_SPEC.replace("methods: [p2e, ppo]", "methods: [p2e]")
                  .replace("seeds: [0, 1]", "seeds: [0]").replace("steps: 256", "steps: 100000"))
    run = tmp_path / "long" / "minigrid_DoorKey-5x5" / "base" / "explore" / "p2e-s0"
    proc = subprocess.Popen([sys.executable, "-m", "sensei.cli", "experiment", str(spec), "--num-cpus", "1"],
                            env=SUBPROCESS_ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        deadline = time.time() + 300
        while not (run / "checkpoints" / "latest.pt").exists():  # the trial is training
            assert time.time() < deadline and proc.poll() is None, "the trial never checkpointed"
            time.sleep(0.5)
        os.kill(proc.pid, signal.SIGINT)  # the experiment alone
        output, _ = proc.communicate(timeout=120)  # it would wait for 100000 steps without passing it on
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, output[-2000:]
    log = (run / "experiment-explore.log").read_text()
    assert "interrupted" in log and not (run / "experiment-explore.json").exists()  # the worker stopped, unfinished
    summary = json.loads((tmp_path / "long" / "summary.json").read_text())
    assert summary["counts"]["pending"] == 1


@pytest.mark.slow
@pytest.mark.parametrize("where", [[], ["--ray"]], ids=["here", "ray"])
def test_a_failing_trial_is_retried_once_then_reported_and_blocks_its_dependents(tmp_path, where):
    spec = _write(tmp_path / "bad.yaml", (
        "envs: [minigrid:Empty-5x5]\nmethods: [p2e]\nseeds: [0]\nsteps: 64\nfinetune_steps: 32\n"
        "presets: [debug]\nmethod_overrides: {p2e: [agent.batch_length=1]}\n"))
    result = _experiment(spec, *where)
    assert result.returncode == 1
    summary = json.loads((tmp_path / "bad" / "summary.json").read_text())
    rows = {r["id"]: r for r in summary["tasks"]}
    failed = rows["minigrid:Empty-5x5/base/explore/p2e-s0"]
    assert failed["status"] == "failed" and failed["attempts"] == 2
    assert "agent.batch_length must be >= 2" in failed["error"]
    for method in ("p2e", "scratch"):
        blocked = rows[f"minigrid:Empty-5x5/base/finetune/{method}-s0"]
        assert blocked["status"] == "blocked" and "explore/p2e-s0 (failed)" in blocked["error"]
    assert "agent.batch_length must be >= 2" in (tmp_path / "bad" / "report" / "report.md").read_text()


def test_env_steps_of_a_folder_ignore_records_without_them(tmp_path):
    from sensei.experiment.runner import last_env_steps

    assert last_env_steps(tmp_path) is None
    (tmp_path / "metrics.jsonl").write_text('{"env_steps": 64}\n{"epoch": 1, "val_loss": 0.5}\n')
    assert last_env_steps(tmp_path) == 64  # a distill folder logs epochs, not env steps


def test_report_of_a_running_experiment_counts_finished_trials_only(tmp_path):
    from sensei.experiment.runner import SUMMARY, current_summary
    from sensei.utils import atomic_write_text

    spec_path = _write(tmp_path / "s.yaml", "envs: [minigrid:DoorKey-5x5]\nmethods: [p2e, random]\n"
                                            "seeds: [0, 1]\nsteps: 200\n")
    spec = load_spec(spec_path)
    out = tmp_path / "s"
    tasks = {t.id: t for t in build_tasks(spec, out)}
    finished = tasks["minigrid:DoorKey-5x5/base/explore/p2e-s0"]
    running = tasks["minigrid:DoorKey-5x5/base/explore/random-s0"]
    for task, counts in ((finished, [3, 4]), (running, [50, 50])):
        _episodes(task.run_dir, counts, [0.0, 0.0])
    for step in finished.steps:  # the marker the worker writes when a step finishes
        atomic_write_text(step.folder / f"experiment-{step.name}.json", json.dumps({"step": step.data()}))
    atomic_write_text(out / SUMMARY, json.dumps({"tasks": [  # an earlier invocation's failure keeps its error
        {"id": "minigrid:DoorKey-5x5/base/explore/p2e-s1", "status": "failed", "error": "boom: exit 2"}]}))

    summary = current_summary(spec, out)
    status = {row["id"]: row["status"] for row in summary["tasks"]}
    assert status[finished.id] == "done" and status[running.id] == "pending"
    assert status["minigrid:DoorKey-5x5/base/explore/p2e-s1"] == "failed"
    assert summary["counts"] == {"done": 1, "failed": 1, "blocked": 0, "pending": 2}
    report = write_experiment_report(summary, out).read_text()
    assert "Trials: 1 done, 1 failed, 0 blocked, 2 not finished yet (left out below)." in report
    assert "| minigrid:DoorKey-5x5/base/explore/p2e-s1 | failed | boom: exit 2 |" in report
    assert "| p2e | 1 |" in report and "| random |" not in report  # the unfinished trial's 100 pickups are not counted


def test_balance_table_averages_the_second_half_of_each_run_then_the_seeds(tmp_path):
    from sensei.experiment.tables import balance_table

    runs = {}
    for method, shares in (("sensei", [(0.5, 0.5), (0.1, 0.9)]), ("p2e", [(1.0, 1.0), (1.0, 1.0)])):
        for seed, (early, late) in enumerate(shares):
            run = tmp_path / f"{method}-s{seed}"
            run.mkdir()
            records = [{"env_steps": 0}]  # before training: no source metrics, left out
            for step, share in zip((100, 200, 300, 400), (early, early, late, late)):  # second half: > 200 steps
                record = {"env_steps": step, "train/expl/adv_share/r_dis": share, "train/expl/return_scale/r_dis": 1.0,
                          "train/expl/adv_abs/r_dis": 9.0}  # adv_abs is not a balance column
                if method == "sensei":
                    record.update({"train/expl/adv_share/r_sem": 1.0 - share, "train/expl/sensei/explore_fraction": 0.0,
                                   "train/expl/sensei/threshold": 3.0})
                records.append(record)
            (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
            runs.setdefault(method, []).append(run)
    runs["random"] = [tmp_path / "random-s0"]
    (tmp_path / "random-s0").mkdir()
    (tmp_path / "random-s0" / "metrics.jsonl").write_text(json.dumps({"env_steps": 5}) + "\n")
    lines = balance_table(runs)
    header = lines[2]
    assert header == ("| method | `adv_share/r_dis` | `adv_share/r_sem` | `return_scale/r_dis` | "
                      "`sensei/explore_fraction` |")
    # sensei seed 0: second-half r_dis shares (0.5, 0.5) -> 0.5, seed 1: (0.9, 0.9) -> 0.9; mean 0.7.
    assert "| sensei | 0.7 | 0.3 | 1 | 0 |" in lines
    assert "| p2e | 1 | – | 1 | – |" in lines
    assert not any(line.startswith("| random") for line in lines)  # no sources logged: no row
    assert balance_table({"random": runs["random"]}) == []


def test_per_seed_table_puts_the_switches_side_by_side_with_an_interval(tmp_path):
    from sensei.experiment.tables import per_seed_table

    runs = {}
    for method, shares in (("sensei", (0.1, 0.2, 0.3)), ("sensei@authors", (0.0, 0.6, 0.9)), ("random", None)):
        for seed in range(3):
            run = tmp_path / f"{method}-s{seed}"
            run.mkdir()
            records = [{"env_steps": 100 * (k + 1), "train/wm/loss": 1.0} for k in range(4)]
            if shares:
                for k, record in enumerate(records):  # the first half's 0.99 is left out
                    record.update({"train/expl/sensei/explore_fraction": shares[seed] if k >= 2 else 0.99,
                                   "train/expl/entropy": 1.0 + seed})
            (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
            runs.setdefault(method, []).append(run)
    lines = per_seed_table(runs, "sensei/explore_fraction")
    assert lines[2] == "| seed | sensei | sensei@authors |"  # random logged no switch: no column
    assert lines[4:7] == ["| 0 | 0.1 | 0 |", "| 1 | 0.2 | 0.6 |", "| 2 | 0.3 | 0.9 |"]
    cell = lines[7].split("|")[2]
    mean, low, high = (float(x) for x in cell.replace("[", "").replace("]", "").replace(",", "").split())
    assert mean == pytest.approx(0.2) and 0.1 <= low < 0.2 < high <= 0.3  # bootstrap CI of [0.1, 0.2, 0.3]
    assert "| 2 | 3 | 3 |" in per_seed_table(runs, "entropy")
    assert per_seed_table({"random": runs["random"]}, "entropy") == []


def test_a_step_finished_by_an_older_sensei_stays_done_when_only_new_keys_at_their_defaults_differ(tmp_path):
    from sensei.experiment.runner import step_done
    from sensei.experiment.tasks import as_recorded, marker_path
    from sensei.utils import atomic_write_text

    text = "envs: [minigrid:Empty-5x5]\nmethods: [p2e]\nsteps: 10\nvariants: {base: [], v: [behavior.beta=2]}\n"
    spec = load_spec(_write(tmp_path / "s.yaml", text))
    tasks = build_tasks(spec, tmp_path / "out")
    for task in tasks:  # finished by an "older sensei": its configs lack behavior.entropy (added since)
        step = task.steps[0]
        old = json.loads(json.dumps(step.data()))
        del old["kwargs"]["cfg"]["behavior"]["entropy"]
        atomic_write_text(marker_path(step.folder, step.name), json.dumps({"step": old, "after": step.after}))
    again = build_tasks(spec, tmp_path / "out")
    assert all(step_done(t.steps[0]) for t in again)
    assert "entropy" not in again[0].steps[0].kwargs["cfg"]["behavior"]  # it runs (resumes) as recorded
    # The new key at another value, or a recorded value that differs, is another call.
    cfg = json.loads(json.dumps(tasks[0].steps[0].kwargs["cfg"]))
    recorded = json.loads(json.dumps(cfg))
    del recorded["behavior"]["entropy"]
    assert as_recorded(cfg, recorded) == recorded
    assert as_recorded({**cfg, "behavior": {**cfg["behavior"], "entropy": 0.003}}, recorded) is None
    assert as_recorded({**cfg, "behavior": {**cfg["behavior"], "beta": 3.0}}, recorded) is None
    assert as_recorded({**cfg, "behavior": {k: v for k, v in cfg["behavior"].items() if k != "beta"}},
                       recorded) is None  # a key removed since
    changed = load_spec(_write(tmp_path / "t.yaml", text.replace("beta=2", "beta=3")))
    assert [step_done(t.steps[0]) for t in build_tasks(changed, tmp_path / "out")] == [True, False]


def test_finished_stages_stay_done_at_another_cpus_per_trial_and_can_be_shared_from(tmp_path):
    from sensei.experiment.runner import step_done
    from sensei.experiment.tasks import as_recorded
    from sensei.utils import atomic_write_text

    text = ("envs: [minigrid:DoorKey-5x5]\nmethods: [{method}]\nseeds: [0]\nsteps: 10\ncollect_steps: 8\n"
            "pairs: 20\ncpus_per_trial: {cpus}\n")
    spec = load_spec(_write(tmp_path / "s.yaml", text.format(method="motif", cpus=1)))
    tasks = build_tasks(spec, tmp_path / "out")
    for task in tasks:  # every step finished at 1 thread
        for step in task.steps:
            step.folder.mkdir(parents=True, exist_ok=True)
            atomic_write_text(step.folder / f"experiment-{step.name}.json",
                              json.dumps({"step": step.data(), "after": step.after}))
    shared = next(t for t in tasks if t.method == "shared")
    assert shared.steps[0].kwargs["cfg"]["agent"]["threads"] == 1
    again = build_tasks(load_spec(_write(tmp_path / "s.yaml", text.format(method="motif", cpus=2))), tmp_path / "out")
    assert all(step_done(s) for t in again for s in t.steps)  # the same calls at 2 threads: nothing redone
    # Another experiment reading those stages in place at another thread count (the case that was refused).
    other = text.format(method="sensei", cpus=2) + f"shared_from: {tmp_path / 'out'}\nout: {tmp_path / 'o2'}\n"
    reader = build_tasks(load_spec(_write(tmp_path / "t.yaml", other)), tmp_path / "o2")
    external = next(t for t in reader if t.method == "shared")
    assert external.external and all(step_done(s) for s in external.steps)
    # What a step computes still counts: any other agent key is another call.
    cfg = json.loads(json.dumps(shared.steps[0].kwargs["cfg"]))
    assert as_recorded({**cfg, "agent": {**cfg["agent"], "threads": 2}}, cfg) == cfg
    assert as_recorded({**cfg, "agent": {**cfg["agent"], "threads": 2, "stoch": 8}}, cfg) is None


def test_a_changed_upstream_call_reruns_everything_that_consumed_it(tmp_path):
    from sensei.experiment.runner import step_done, task_done
    from sensei.utils import atomic_write_text

    text = ("envs: [minigrid:DoorKey-5x5]\nmethods: [sensei, p2e]\nseeds: [0]\nsteps: 10\nfinetune_steps: 5\n"
            "collect_steps: 8\npairs: {pairs}\n")
    spec = load_spec(_write(tmp_path / "s.yaml", text.format(pairs=20)))
    tasks = {t.id.rsplit("/", 2)[-2] + "/" + t.method: t for t in build_tasks(spec, tmp_path / "out")}
    for task in tasks.values():  # every step finished with today's calls
        for step in task.steps:
            step.folder.mkdir(parents=True, exist_ok=True)
            atomic_write_text(step.folder / f"experiment-{step.name}.json",
                              json.dumps({"step": step.data(), "after": step.after}))
    assert all(task_done(t) for t in tasks.values())

    spec = load_spec(_write(tmp_path / "s.yaml", text.format(pairs=30)))  # only the annotate call changes
    again = {t.id.rsplit("/", 2)[-2] + "/" + t.method: t for t in build_tasks(spec, tmp_path / "out")}
    collect, annotate, distill = again["minigrid:DoorKey-5x5/shared"].steps
    assert step_done(collect) and not step_done(annotate)
    assert not step_done(distill)  # same call, but after labels that change
    assert not task_done(again["explore/sensei"]) and not task_done(again["finetune/sensei"])  # transitively
    assert task_done(again["explore/p2e"]) and task_done(again["finetune/p2e"])  # consumed nothing that changed

    # Re-running a stale step would resume its old folder: it stops with the two ways out instead.
    from sensei.experiment.runner import run_step

    with pytest.raises(SenseiError, match=r"distill in .* has changed since; move .* aside .* or delete "
                                          r".*experiment-distill\.json"):
        run_step(distill, threads=1)
    assert not (distill.folder / "experiment-distill.log").exists()  # nothing was started

    # A marker written before fingerprints existed has no "after": it still counts as finished.
    step = again["explore/p2e"].steps[0]
    atomic_write_text(step.folder / "experiment-explore.json", json.dumps({"step": step.data()}))
    assert step_done(step)


def _finish(task):
    from sensei.utils import atomic_write_text

    for step in task.steps:  # the markers a finished step leaves
        atomic_write_text(step.folder / f"experiment-{step.name}.json", json.dumps({"step": step.data()}))


@pytest.mark.parametrize("on_ray", [False, True], ids=["here", "ray"])
def test_an_interrupted_wave_leaves_its_unfinished_trials_pending_and_runs_no_later_wave(tmp_path, monkeypatch,
                                                                                         on_ray):
    import _thread
    import threading

    import ray

    from sensei.experiment import runner

    spec = load_spec(_write(tmp_path / "s.yaml", "envs: [minigrid:DoorKey-5x5]\nmethods: [p2e, random]\n"
                                                 "seeds: [0]\nsteps: 200\nfinetune_steps: 32\ncpus_per_trial: 1\n"))
    out = tmp_path / "s"
    calls = []

    def interrupted_fit(wave, k, spec, out, status_dir):  # Tune after a Ctrl-C: one trial done, one stopped
        calls.append([t.id for t in wave])
        _finish(wave[0])
        return {t.id: None for t in wave[:2]}  # the stopped trial ends without an error; the rest never started

    tries: list[str] = []
    finished = threading.Event()

    def local_trial(task, status_dir, threads, retries, stop):  # here: the first finishes, the second gets Ctrl-C
        tries.append(task.id)
        if len(tries) == 1:
            calls.append([task.id])
            _finish(task)
            finished.set()
            return None
        finished.wait(10)
        _thread.interrupt_main()  # the KeyboardInterrupt of a Ctrl-C, in the main thread
        assert stop.wait(10)  # the pool tells the trials to stop (no retry after the interrupt)
        return None

    monkeypatch.setattr(ray, "init", lambda **kwargs: None)
    monkeypatch.setattr(ray, "shutdown", lambda: None)
    monkeypatch.setattr(runner, "_fit", interrupted_fit)
    monkeypatch.setattr(runner, "_local_trial", local_trial)
    with pytest.raises(KeyboardInterrupt, match="unfinished"):
        runner.run_experiment(spec, out, num_cpus=2, ray=on_ray)
    assert len(calls) == 1  # the finetune wave, which needs the explored runs, did not start
    if not on_ray:
        assert len(tries) == 2  # the two explore trials ran side by side, neither again
    summary = json.loads((out / runner.SUMMARY).read_text())
    status = {row["id"]: row["status"] for row in summary["tasks"]}
    assert status[calls[0][0]] == "done"
    cut = calls[0][1:] if on_ray else tries[1:]
    assert cut and all(status[task_id] == "pending" for task_id in cut)  # not "done": it was cut off
    assert summary["counts"]["failed"] == 0 and summary["counts"]["pending"] == len(status) - 1


def test_trial_errors_skip_trials_an_interrupt_kept_from_starting():
    from types import SimpleNamespace

    from sensei.experiment.runner import trial_errors

    boom = RuntimeError("Traceback ...\nsensei.errors.SenseiError: explore failed (exit 2): boom")
    results = [SimpleNamespace(config=None, error=None), SimpleNamespace(config={"task": "a"}, error=None),
               SimpleNamespace(config={"task": "b"}, error=boom)]
    assert trial_errors(results) == {"a": None, "b": "explore failed (exit 2): boom"}


def test_shared_from_reads_another_experiments_finished_shared_stages_and_never_runs_them(tmp_path, monkeypatch):
    from sensei.experiment import runner

    head = "envs: [minigrid:Empty-5x5]\nmethods: [motif]\nseeds: [0]\nsteps: 10\ncollect_steps: 20\npairs: 4\n"
    owner = build_tasks(load_spec(_write(tmp_path / "a.yaml", head)), tmp_path / "a")[0]
    spec = load_spec(_write(tmp_path / "b.yaml", head + "shared_from: a\nvariants: {ent: [behavior.entropy=0.01]}\n"))
    assert spec.shared_from == str((tmp_path / "a").resolve())  # relative to the spec file, like out
    shared, explore = build_tasks(spec, tmp_path / "b")
    assert shared.external and shared.run_dir == owner.run_dir and not owner.external
    assert explore.steps[0].kwargs["motif"] == str(owner.run_dir)  # explores with the other experiment's R_psi
    assert explore.run_dir.is_relative_to((tmp_path / "b").resolve())  # into this experiment's folder

    ran = []
    monkeypatch.setattr(runner, "_local_trial",
                        lambda task, status_dir, threads, retries, stop: ran.append(task.id) or _finish(task))

    def statuses(the_spec, out):
        summary = runner.run_experiment(the_spec, tmp_path / out, num_cpus=1)
        return {row["id"]: (row["status"], row["error"]) for row in summary["tasks"]}

    status = statuses(spec, "b")  # not finished there: nothing runs, and the error names the fix
    assert ran == [] and status[shared.id][0] == "blocked" and "are not finished" in status[shared.id][1]
    assert "leave out shared_from" in status[shared.id][1] and status[explore.id][0] == "blocked"
    _finish(owner)  # the owner's shared stages finished, with these settings
    assert statuses(spec, "b") == {shared.id: ("done", None), explore.id: ("done", None)}
    assert ran == [explore.id]  # only this experiment's own trial ran
    other = load_spec(_write(tmp_path / "c.yaml", head.replace("pairs: 4", "pairs: 5") + "shared_from: a\n"))
    status = statuses(other, "c")  # other annotation settings: those stages are not this spec's
    assert "other settings" in status[build_tasks(other, tmp_path / "c")[0].id][1] and ran == [explore.id]
    with pytest.raises(ConfigError, match="own folder"):
        load_spec(_write(tmp_path / "d.yaml", head + "shared_from: d\n"))
