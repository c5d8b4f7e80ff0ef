"""The newcomer's path (issue 25): a CLI that answers at once with full help, an SB3-like policy API,
a progress line that fits 80 columns, reports that say what their run is, docs written for users."""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
ENV = {**os.environ, "PYTHONPATH": str(ROOT / "src")}


def _python(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, timeout=120,
                          check=True).stdout


def _subparsers():
    from sensei.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return parser, sub.choices


# ---- the CLI -----------------------------------------------------------------------------------
def test_help_and_version_import_no_torch():
    commands = [name for name in _subparsers()[1]]
    out = _python(f"""
import contextlib, io, sys
from sensei.cli import build_parser, main
build_parser()
for argv in [["--help"], ["--version"]] + [[c, "--help"] for c in {commands!r}]:
    with contextlib.redirect_stdout(io.StringIO()):
        try:
            main(argv)
        except SystemExit:
            pass
print(sorted(m for m in ("torch", "gymnasium", "numpy") if m in sys.modules))
""")
    assert out.strip().splitlines()[-1] == "[]"


def test_import_sensei_is_lazy_but_complete():
    assert _python("import sys, sensei; print('torch' in sys.modules)").strip() == "False"
    import sensei

    for name in sensei.__all__:
        assert getattr(sensei, name) is not None, name
    assert callable(sensei.annotate) and callable(sensei.pipeline) and callable(sensei.load_policy)


def test_every_command_has_a_description_and_every_flag_a_help_line():
    _, commands = _subparsers()
    for name, parser in commands.items():
        assert parser.description, f"sensei {name} has no description"
        assert "``" not in parser.description and ":class:" not in parser.description, name  # no raw RST
        for action in parser._actions:
            if not isinstance(action, argparse._HelpAction):
                assert action.help, f"sensei {name} {action.option_strings or action.dest} has no help"


def test_behaviour_flags_list_every_behaviour_and_check_the_name():
    from sensei.cli import build_parser
    from sensei.config.behaviors import BEHAVIORS

    _, commands = _subparsers()
    help_text = next(a.help for a in commands["train"]._actions if a.dest == "behavior")
    for name in BEHAVIORS:
        assert re.search(rf"\b{name}\b", help_text), name
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--run-dir", "r", "--behavior", "sensi"])
    assert build_parser().parse_args(["train", "--run-dir", "r", "--behavior", "p2e"]).behavior == "p2e"
    with pytest.raises(SystemExit):  # explore takes the semantic behaviours only
        build_parser().parse_args(["explore", "--motif", "m", "--run-dir", "r", "--behavior", "p2e"])


def test_experiment_help_prints_the_spec_format_and_example_a_valid_spec(tmp_path, capsys):
    from sensei.cli import main
    from sensei.experiment.spec import load_spec

    _, commands = _subparsers()
    text = commands["experiment"].format_help()
    for key in ("envs:", "methods:", "seeds:", "steps:", "method_overrides:", "cpus_per_trial:"):
        assert key in text, key
    assert "sensei.experiment.spec" not in text.split("positional arguments")[-1]
    assert main(["experiment", "--example"]) == 0
    spec = tmp_path / "spec.yaml"
    spec.write_text(capsys.readouterr().out)
    assert load_spec(spec).steps == 50000


def test_every_config_key_has_help_text():
    from sensei.config import keys_help

    assert [key for key, _, text in keys_help() if not text] == []


def test_envs_renders_rich_markup(monkeypatch, capsys):
    from sensei.cli.envs import show_envs
    from sensei.envs import base

    fake = base.FamilyInfo(family="fakefam", description="a family [not] installed", extra="fake",
                           ids=("fakefam:x",), missing=("pip install fake",))
    monkeypatch.setattr(base, "list_envs", lambda: [fake])
    show_envs(argparse.Namespace())
    out = capsys.readouterr().out
    assert "fakefam: a family [not] installed" in out and "[bold]" not in out and "pip install fake" in out


def test_demo_accepts_set(monkeypatch):
    import sensei.stages
    from sensei.cli import main

    seen = {}

    def fake_pipeline(root, cfg):
        seen["cfg"] = cfg
        return argparse.Namespace(report="r.md")

    monkeypatch.setattr(sensei.stages, "pipeline", fake_pipeline)
    assert main(["demo", "--run-dir", "d", "--no-progress", "--set", "agent.threads=1",
                 "--set", "pipeline.explore_steps=10"]) == 0
    assert seen["cfg"].agent.threads == 1 and seen["cfg"].pipeline.explore_steps == 10
    assert seen["cfg"].env.id == "minigrid:DoorKey-5x5"  # still the demo preset


def test_a_failed_command_leaves_no_empty_folder(tmp_path, monkeypatch, capsys):
    from sensei.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["train", "--env", "foo:bar", "--run-dir", "r1"]) == 2
    assert "unknown env family" in capsys.readouterr().err
    assert not (tmp_path / "r1").exists()
    assert main(["train", "--env", "foo:bar", "--run-dir", "runs/deep/r2"]) == 2
    assert not (tmp_path / "runs").exists()
    (tmp_path / "kept").mkdir()  # a folder that was there before is left alone
    assert main(["train", "--env", "foo:bar", "--run-dir", "kept"]) == 2
    assert (tmp_path / "kept").is_dir()


# ---- the policy API ----------------------------------------------------------------------------
def _tiny_run(run_dir: Path, env_id: str = "minigrid:DoorKey-5x5", steps: int = 96, **extra) -> Path:
    import sensei

    overrides = [f"env.id={env_id}", "env.max_steps=30", "run.prefill=48", "agent.train_ratio=8",
                 "run.progress=false", "run.log_every=48", "run.checkpoint_every=48",
                 *(f"{k}={v}" for k, v in extra.items())]
    sensei.train(run_dir, sensei.load_config("debug", overrides), behavior="p2e", steps=steps)
    return run_dir


def _readme_block(tag: str) -> str:
    match = re.search(rf"<!-- {tag} -->\s*```python\n(.*?)```", README.read_text(), re.S)
    assert match, f"README.md lost its <!-- {tag} --> block"
    return match.group(1)


def test_the_readme_policy_example_plays_an_episode_from_a_run_folder(tmp_path, monkeypatch, capsys):
    pytest.importorskip("minigrid")
    monkeypatch.chdir(tmp_path)
    _tiny_run(Path("runs/api/sensei"))
    capsys.readouterr()
    exec(compile("import sensei\n" + _readme_block("policy-example"), "README.md", "exec"), {})
    out = capsys.readouterr().out.strip().splitlines()[-1]
    assert out.startswith("Policy(explore of runs/api/sensei: p2e on minigrid:DoorKey-5x5")
    assert "96 env steps" in out and float(out.split()[-1]) >= 0.0


def test_predict_gives_env_actions_and_carries_the_state(tmp_path):
    pytest.importorskip("minigrid")
    import sensei
    from sensei.errors import SenseiError

    run = _tiny_run(tmp_path / "run")
    policy = sensei.load_policy(run / "checkpoints" / "latest.pt", which="task")  # the loader reads a checkpoint
    assert policy.counters["env_steps"] == 96 and policy.run_dir == run
    env = policy.make_env()
    obs, _ = env.reset(seed=3)
    first, state = policy.predict(obs)
    assert isinstance(first, int) and env.action_space.contains(first)
    obs, *_ = env.step(first)
    _, carried = policy.predict(obs, state)
    _, fresh = policy.predict(obs, state, episode_start=True)
    assert not (carried["deter"] == fresh["deter"]).all()  # the state was carried, not restarted
    batch = {k: v[None].repeat(3, 0) for k, v in obs.items()}
    actions, _ = policy.predict(batch, deterministic=False)
    assert actions.shape == (3,) and all(env.action_space.contains(int(a)) for a in actions)
    env.close()
    sample, _ = sensei.load_policy(run, which="explore").predict(obs, deterministic=False)
    assert env.action_space.contains(sample)
    with pytest.raises(SenseiError, match="which must be one of"):
        sensei.load_policy(run, which="greedy")
    with pytest.raises(SenseiError, match="no checkpoint"):
        (tmp_path / "empty").mkdir()
        sensei.load_policy(tmp_path / "empty")


def test_predict_converts_box_actions_to_env_units(tmp_path):
    pytest.importorskip("pygame")
    import sensei

    run = _tiny_run(tmp_path / "pendulum", "gym:Pendulum-v1", steps=64)
    policy = sensei.load_policy(run)
    env = policy.make_env()
    obs, _ = env.reset(seed=0)
    state = None
    for _ in range(5):
        action, state = policy.predict(obs, state, deterministic=False)
        assert action.shape == env.action_space.shape and action.dtype == env.action_space.dtype
        assert env.action_space.contains(action)
        obs, *_ = env.step(action)
    env.close()


def test_load_policy_reads_a_saved_agent_too(tmp_path):
    pytest.importorskip("minigrid")
    import sensei

    run = _tiny_run(tmp_path / "run")
    saved = tmp_path / "agent.pt"
    sensei.load_policy(run).agent.save(saved)
    policy = sensei.load_policy(saved, which="explore")
    env = policy.make_env()
    obs, _ = env.reset(seed=0)
    assert env.action_space.contains(policy.predict(obs)[0])
    env.close()


# ---- the progress line -------------------------------------------------------------------------
def test_the_progress_line_fits_80_columns_dropping_extras_first():
    import io

    from rich.console import Console

    from sensei.progress import ProgressBar, fit_line
    from sensei.run import status_parts

    record = {"env_steps": 123456, "updates": 4000, "fps": 12.3, "updates_per_s": 0.75, "train/wm/loss": 1234.5678}
    console = Console(file=io.StringIO(), width=80, force_terminal=True)
    bar = ProgressBar(500000, "sensei minihack:KeyRoom-S15", done=123456, console=console,
                      fields={"status": status_parts(record)}, eta_after=1000)
    try:
        line = bar.render(bar._bar.tasks[0], 80).plain
    finally:
        bar.close()
    assert len(line) <= 79 and "123456/500000" in line and " eta " in line
    assert "ups 0.75" in line  # the most telling extra stays, the later ones went first
    label, width, shown = fit_line("sensei minihack:KeyRoom-S15", 123456, 500000, 65.0, 600.0,
                                   status_parts(record), 80)
    assert shown == status_parts(record)[:len(shown)] and len(shown) < 3 and width >= 6
    _, _, everything = fit_line("p2e", 10, 100, 1.0, 2.0, status_parts(record), 200)
    assert everything == status_parts(record)  # a wide terminal shows them all
    label, width, shown = fit_line("a-very-long-label " * 5, 10**7, 10**8, 1e5, 1e5, ["x" * 50], 60)
    assert shown == [] and len(label) == 12 and label.endswith("…") and width >= 3
    assert len(label) + 1 + width + 1 + len(f"{10**7}/{10**8} 27:46:40 eta 27:46:40") <= 59


def test_the_status_says_prefill_until_something_trains():
    from sensei.run import status_parts, status_text

    assert status_parts({"env_steps": 0, "updates": 0, "episodes": 0}) == ["prefill"]
    assert status_text({"env_steps": 200, "updates": 0, "fps": 55.0, "updates_per_s": 0.0}) == "prefill fps 55"
    assert status_text({"env_steps": 400, "updates": 3, "fps": 9.6, "updates_per_s": 0.5, "train/wm/loss": 2.0}) \
        == "ups 0.50 fps 10 wm_loss 2"


def test_the_eta_is_smoothed_and_skips_the_prefill():
    from sensei.progress import _Rate

    total, done, now = 100_000, 0, 0.0
    rate = _Rate(done, start_after=1000)
    while done < 1000:  # prefill: random steps at 500/s are not counted
        now, done = now + 1.0, done + 500
        rate.observe(done, now)
    assert rate.eta(done, total) is None or rate.value < 50
    etas = []
    for second in range(1, 1201):  # training: 10 steps/s and 30 steps/s in alternating 20 s spells
        now, done = now + 1.0, done + (10 if (second // 20) % 2 else 30)
        rate.observe(done, now)
        if second > 300:
            etas.append(rate.eta(done, total) + (now - 300))  # the predicted finish time, as a wall-clock time
    assert max(etas) / min(etas) < 1.25  # instantaneous rates differ 3x; the predicted finish barely moves
    assert abs(rate.value - 20.0) < 3.0


# ---- reports -----------------------------------------------------------------------------------
def _run_with_steps_after_its_checkpoint(tmp_path) -> Path:
    """A tiny run, then what a run still going (or killed) leaves: a chunk and episode rows the checkpoint
    does not count."""
    import shutil

    from sensei.data import chunks

    run = _tiny_run(tmp_path / "run", steps=96)
    last = chunks.list_chunks(run)[-1]
    shutil.copy(last, last.with_name(f"{int(last.stem) + 1:06d}.npz"))
    records = [json.loads(line) for line in (run / "episodes.jsonl").read_text().splitlines()]
    extra = {**records[-1], "env_steps": 500, "episode": 12345, "interactions/picked_up": 7}
    with open(run / "episodes.jsonl", "a") as fh:
        fh.write(json.dumps(extra) + "\n")
    return run


def test_reports_read_only_checkpointed_steps_and_open_with_what_was_run(tmp_path):
    pytest.importorskip("minigrid")
    from sensei.report.coverage import coverage
    from sensei.report.markdown import write_report
    from sensei.report.plots import interaction_totals
    from sensei.rundir import RunFolder

    run = _run_with_steps_after_its_checkpoint(tmp_path)
    counters = RunFolder(run).counters()
    cov = coverage([run])
    assert cov.steps == counters["env_steps"] == 96  # the checkpoint's steps, not the 96 + a chunk on disk
    totals = interaction_totals(run)
    for name, grid in cov.interactions.items():  # the map's legend counts what the table counts
        assert int(grid.sum()) == totals.get(name, 0), name
    text = write_report({"p2e": [run]}, tmp_path / "report", title="t").read_text()
    body = text.split("## What was run", 1)[1]
    row = next(line for line in body.splitlines() if line.startswith("| p2e | `run` |"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[2:4] == ["p2e", "minigrid:DoorKey-5x5"] and cells[4].startswith("debug (deter 64")
    assert cells[5:] == ["96", str(counters["updates"]), str(counters["episodes"])]
    assert text.index("## What was run") < text.index("## Interactions")
    assert "12345" not in text  # the row logged after the checkpoint is left out
    assert f"| p2e | 1 | {counters['episodes']} |" in text


def test_one_seed_shows_a_value_not_a_zero_spread(tmp_path):
    from sensei.report.markdown import write_report

    run = tmp_path / "p0"
    run.mkdir()
    (run / "episodes.jsonl").write_text(json.dumps({"env_steps": 100, "return": 1.0, "interactions/key": 3}) + "\n")
    text = write_report({"p2e": [run]}, tmp_path / "report", title="t").read_text()
    assert "| p2e | 1 | 1 | 3.0 |" in text and "± 0.0" not in text
    pytest.importorskip("rliable")
    from sensei.experiment.stats import fmt, interval

    assert fmt(*interval([5.0])) == "5.0" and fmt(*interval([4.0, 6.0])) == "5.0 ± 1.0"


def test_the_openloop_animation_labels_its_rows():
    from sensei.report.openloop import GAP, LABEL_WIDTH, ROW_LABELS, OpenLoop, animation_frames

    white = np.full((2, 10, 64, 64, 3), 255, np.uint8)
    frames = animation_frames(OpenLoop(white, white.copy(), context=5))
    for r in range(len(ROW_LABELS)):
        band = frames[0, 4 + r * (64 + GAP):4 + r * (64 + GAP) + 64, :LABEL_WIDTH]
        assert (band.min(axis=-1) < 100).sum() > 15, ROW_LABELS[r]  # text drawn in the margin of each row


def test_the_r_sem_episode_plot_is_not_titled_by_a_hash(tmp_path, monkeypatch):
    import matplotlib.figure

    from sensei.motif.plot import Episode, plot_episode

    titles = []
    real = matplotlib.figure.Figure.suptitle
    monkeypatch.setattr(matplotlib.figure.Figure, "suptitle",
                        lambda self, t, **kw: titles.append(t) or real(self, t, **kw))
    frames = [np.zeros((32, 32, 3), np.uint8)] * 8
    episode = Episode(3111801906733814211, np.linspace(0, 1, 8).astype(np.float32), frames, {})
    plot_episode(episode, tmp_path / "e.png", n_frames=2)
    assert titles and "3111801906733814211" not in titles[0] and "8 steps" in titles[0]


def test_experiment_warnings_reach_the_console_summary_and_the_report(tmp_path, capsys):
    pytest.importorskip("rliable")
    from sensei.experiment.report import write_experiment_report
    from sensei.experiment.runner import current_summary, print_summary
    from sensei.experiment.spec import load_spec
    from sensei.experiment.tasks import build_tasks

    spec_path = tmp_path / "s.yaml"
    spec_path.write_text("envs: [minigrid:DoorKey-5x5]\nmethods: [p2e]\nseeds: [0]\nsteps: 200\n")
    spec, out = load_spec(spec_path), tmp_path / "s"
    task = build_tasks(spec, out)[0]
    task.run_dir.mkdir(parents=True)
    stuck = "SENSEI's switch has stayed in 'go' mode on every imagined step for 3 log intervals"
    (task.run_dir / "experiment-explore.log").write_text(
        f"$ sensei.phases.train(...)\nsensei: warning: {stuck}\nstep 200\nsensei: warning: {stuck}\n")
    summary = current_summary(spec, out)
    assert summary["tasks"][0]["warnings"] == [stuck]  # once, however often the log repeats it
    print_summary(summary)
    assert f"warning: {task.id}: {stuck}" in capsys.readouterr().out
    report = write_experiment_report(summary, out).read_text()
    assert "## Warnings from the trials" in report and stuck in report


# ---- docs --------------------------------------------------------------------------------------
def test_the_readme_is_current_and_agrees_with_the_cli():
    text = README.read_text()
    assert "in progress" not in text.lower()  # the CPU reproduction has finished
    assert "cpu-reproduction.md" in text and "null result" in text
    gpu = text.split("## Running on a GPU", 1)[1].split("\n## ", 1)[0]
    assert "estimate" in gpu and "benchmarks/gpu.py" in gpu and "GB" in gpu and "100K" in gpu
    parser, commands = _subparsers()
    demo_help = " ".join([parser.format_help(), commands["demo"].format_help()]).replace("\n", " ")
    demo_help = re.sub(r"\s+", " ", demo_help)
    said = set(re.findall(r"about (\d+)\s+minutes", text.split("## Python API")[0].replace("\n", " ")))
    assert said and said == set(re.findall(r"about (\d+) minutes", demo_help))  # the same demo time
