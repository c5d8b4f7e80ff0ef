"""The run folder (sensei.rundir): a folder written by the previous code resumes; the one resume rule set;
errors with a fix; the loop's schedules.

The old-format folder is written by hand, file by file, the way the code before the RunFolder wrote
it (config.yaml, run.json, replay chunks, checkpoints/latest.pt and previous.pt with their dict keys,
metrics.jsonl and episodes.jsonl with rows past the checkpoint): a change to what a run folder holds
that old folders cannot follow fails here.
"""

import json
import random

import numpy as np
import pytest
import torch
import yaml

pytest.importorskip("minigrid")

from reliability_helpers import cli, error_line, garble  # noqa: E402
from sensei import paths  # noqa: E402
from sensei.config import load_config, to_dict  # noqa: E402
from sensei.data import chunks  # noqa: E402
from sensei.errors import ConfigError, SenseiError  # noqa: E402
from sensei.rundir import TRAINING_RULES, ResumeRules, RunFolder  # noqa: E402
from sensei.schedule import Every, Ratio  # noqa: E402
from sensei.utils import read_jsonl  # noqa: E402

ENV = "minigrid:DoorKey-5x5"
STREAM = "0123456789ab-0"
#: What the previous code put in checkpoints/latest.pt and run.json.
OLD_CHECKPOINT_KEYS = {"agent", "counters", "totals", "replay", "torch_rng", "numpy_rng", "python_rng", "config"}
OLD_RUN_INFO_KEYS = {"kind", "env", "behavior", "initial_dataset", "init_from", "replay_sources", "created",
                     "precision"}


def _cfg(steps):
    return load_config("debug", [f"env.id={ENV}", f"run.steps={steps}", "behavior.name=p2e", "run.progress=false",
                                 "env.max_steps=200", "run.prefill=16", "agent.train_ratio=8", "replay.chunk=8",
                                 "run.log_every=8", "run.checkpoint_every=1000", "agent.threads=1"])


def _old_step(obs, info, action, reward, is_first, is_last, is_terminal, episode, index):
    """One replay step with the keys the previous loop stored."""
    step = {"image": obs["image"], "action": np.asarray(action, np.float32), "reward": np.float32(reward),
            "is_first": is_first, "is_last": is_last, "is_terminal": is_terminal, "episode": np.int64(episode),
            "step": np.int32(index), "oracle_score": np.float32(info["oracle_score"]),
            "interactions": info["interactions"], "oracle": info["oracle"],
            "task_rewards": info.get("task_rewards", {}), "frames": info["frames"]}
    if "vector" in obs:
        step["vector"] = obs["vector"]
    return step


def write_old_run_folder(run_dir, cfg):
    """A p2e run folder as the previous code left it after a kill at step 32: checkpoints at steps 12
    (previous.pt) and 24 (latest.pt), a replay chunk and log rows written after the last one."""
    from sensei.agent import Agent
    from sensei.data.replay import Replay
    from sensei.envs.base import make_env

    env = make_env(cfg.env.id, max_steps=cfg.env.max_steps, **cfg.env.kwargs)
    agent = Agent(env.observation_space, env.action_space, cfg)
    replay = Replay(run_dir, cfg.replay, seed=cfg.run.seed)
    rng = np.random.default_rng(0)
    dim = int(env.action_space.n)
    obs, info = env.reset(seed=cfg.env.seed)
    replay.add(STREAM, _old_step(obs, info, np.zeros(dim), 0.0, True, False, False, 7, 0))
    for step in range(1, 33):
        action = np.eye(dim, dtype=np.float32)[rng.integers(dim)]
        obs, reward, terminated, truncated, info = env.step(int(action.argmax()))
        assert not (terminated or truncated)  # 32 random steps of a 200-step episode
        replay.add(STREAM, _old_step(obs, info, action, reward, False, False, False, 7, step - 1))
        if step in (12, 24):
            replay.flush()
            state = {"agent": agent.checkpoint_state(), "counters": {"env_steps": step, "updates": 0, "episodes": 0},
                     "totals": {}, "replay": replay.state(), "torch_rng": torch.get_rng_state(),
                     "numpy_rng": np.random.get_state(), "python_rng": random.getstate(), "config": to_dict(cfg)}
            (run_dir / "checkpoints").mkdir(exist_ok=True)
            if step == 24:
                (run_dir / "checkpoints" / "latest.pt").replace(run_dir / "checkpoints" / "previous.pt")
            torch.save(state, run_dir / "checkpoints" / "latest.pt")
    replay.flush()  # the chunk a kill left behind, past the checkpoint
    env.close()
    (run_dir / "config.yaml").write_text("# behavior.variant=...\n# this start: agent.precision=fp32\n"
                                         + yaml.safe_dump(to_dict(cfg), sort_keys=False))
    (run_dir / "run.json").write_text(json.dumps(
        {"kind": "train", "env": ENV, "behavior": "p2e", "initial_dataset": False, "init_from": None,
         "replay_sources": [], "created": "2026-01-02T03:04:05",
         "precision": {"chosen": "fp32", "reason": "agent.precision=fp32"}}, indent=1))
    rows = [{"env_steps": s, "updates": 0, "episodes": 0, "replay_steps": s + 1, "old": True} for s in (8, 16, 24, 32)]
    (run_dir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (run_dir / "episodes.jsonl").write_text(json.dumps({"env_steps": 28, "episode": 5, "length": 3, "return": 0.0,
                                                        "old": True}) + "\n")
    (run_dir / "tb").mkdir()


def test_a_run_folder_written_by_the_previous_code_resumes_from_its_checkpoint(tmp_path, capsys):
    from sensei.run import TrainingRun

    cfg = _cfg(40)
    write_old_run_folder(tmp_path, cfg)
    assert len(chunks.streams(tmp_path)[STREAM]) == 5  # 4 counted by latest.pt + 1 written after it
    counters = TrainingRun(cfg, tmp_path).run()
    assert "resumed" in capsys.readouterr().out
    assert counters["env_steps"] == 40 and counters["updates"] == int((40 - 16) * 8 / (4 * 16))
    assert len(chunks.streams(tmp_path)[STREAM]) == 4  # the chunk past the checkpoint is dropped
    metrics = read_jsonl(tmp_path / "metrics.jsonl")
    assert [r["env_steps"] for r in metrics if r.get("old")] == [8, 16, 24]
    assert [r["env_steps"] for r in metrics if not r.get("old")] == [32, 40]
    assert not any(r.get("old") for r in read_jsonl(tmp_path / "episodes.jsonl"))
    latest = torch.load(tmp_path / paths.CHECKPOINT_FILE, weights_only=False)
    previous = torch.load(tmp_path / paths.PREVIOUS_CHECKPOINT_FILE, weights_only=False)
    assert set(latest) == OLD_CHECKPOINT_KEYS and latest["counters"]["env_steps"] == 40
    assert previous["counters"]["env_steps"] == 24  # the old latest.pt, kept as the fallback
    info = json.loads((tmp_path / "run.json").read_text())
    # the old manifest's keys, plus what this start records of itself (its compile decision)
    assert set(info) == OLD_RUN_INFO_KEYS | {"compile"} and info["created"] == "2026-01-02T03:04:05"
    assert TrainingRun(_cfg(40), tmp_path).run() == counters  # complete: nothing to do


def test_an_old_folder_with_a_torn_latest_checkpoint_resumes_from_previous(tmp_path, capsys):
    from sensei.run import TrainingRun
    from sensei.trained import agent_from

    cfg = _cfg(32)
    write_old_run_folder(tmp_path, cfg)
    garble(tmp_path / paths.CHECKPOINT_FILE, "truncate")
    assert RunFolder(tmp_path).read_checkpoint(quiet=True)["counters"]["env_steps"] == 12
    agent_from(tmp_path)  # eval falls back as the trainer does
    assert "previous.pt" in capsys.readouterr().err
    assert TrainingRun(cfg, tmp_path).run()["env_steps"] == 32
    err = capsys.readouterr().err
    assert "resuming from" in err and "quarantine" in err
    assert (tmp_path / paths.QUARANTINE_DIR / paths.CHECKPOINT_FILE).exists()
    assert [r["env_steps"] for r in read_jsonl(tmp_path / "metrics.jsonl") if r.get("old")] == [8]


def test_a_run_folder_with_no_readable_checkpoint_is_one_error_line_with_the_fix(tmp_path, capsys):
    write_old_run_folder(tmp_path, _cfg(32))
    garble(tmp_path / paths.CHECKPOINT_FILE, "truncate")
    garble(tmp_path / paths.PREVIOUS_CHECKPOINT_FILE, "garble")
    with pytest.raises(SenseiError) as caught:
        RunFolder(tmp_path).read_checkpoint()
    assert caught.value.fix == f"`sensei doctor {tmp_path} --fix` moves it aside so that the run restarts from step 0"
    assert str(caught.value) == f"{caught.value.problem}; {caught.value.fix}"
    rc, _, err = cli(["eval", tmp_path], capsys)
    error_line(rc, err, "previous.pt", "no earlier checkpoint is readable; `sensei doctor")


# -- the one rule set -------------------------------------------------------------------------------
def test_training_rules_allow_the_free_keys_and_name_every_refused_one():
    saved, longer = _cfg(40), _cfg(80)
    longer.run.log_every, longer.agent.threads, longer.annotate.pairs = 50, 2, 7  # annotate: not a training section
    assert TRAINING_RULES.refused(saved, longer) == []
    changed = _cfg(40)
    changed.agent.deter, changed.run.prefill = 32, 8
    assert TRAINING_RULES.refused(saved, changed) == ["agent.deter", "run.prefill"]
    with pytest.raises(ConfigError) as caught:
        TRAINING_RULES.check(saved, changed, "RUN was started with another config",
                             "resume with the same settings or choose a new --run-dir")
    assert str(caught.value) == ("RUN was started with another config (agent.deter: 64 -> 32, run.prefill: 16 -> 8); "
                                 "resume with the same settings or choose a new --run-dir")


def test_grow_keys_reopen_their_stage_and_refuse_to_shrink():
    rules = ResumeRules(free=frozenset({"progress"}), grow={"collect": "collect", "epochs": "distill"})
    saved = {"collect": 10, "epochs": 5, "lr": 0.1, "progress": True}
    assert rules.refused(saved, {**saved, "progress": False, "epochs": 9}) == []
    assert rules.reopens(saved, {**saved, "epochs": 9}) == "distill"
    assert rules.reopens(saved, {**saved, "epochs": 9, "collect": 20}) == "collect"
    assert rules.reopens(saved, saved) is None
    assert rules.refused(saved, {**saved, "collect": 5, "lr": 0.2}) == ["collect", "lr"]
    assert rules.describe(saved, {**saved, "collect": 5}, ["collect"]) == "collect: 10 -> 5; collect can only grow"


def test_fixed_keys_alone_are_compared_and_a_key_saved_before_it_existed_is_not():
    rules = ResumeRules(fixed=("model", "seed"))
    saved = {"model": "gpt-4o", "run_dir": "/old/place"}  # a store older than its "seed" entry
    assert rules.refused(saved, {"model": "gpt-4o", "seed": "3", "run_dir": "/new/place"}) == []
    with pytest.raises(ConfigError, match=r"job 'a' was created with other settings \(model: gpt-4o -> o3\); "
                                          r"re-run with the same settings"):
        rules.check(saved, {"model": "o3", "seed": "0"}, "job 'a' was created with other settings",
                    "re-run with the same settings to resume, or pass --job NEW_NAME")


def test_the_pipeline_rules_refuse_a_shrink_and_reopen_the_grown_stage(tmp_path):
    from sensei.stages import PIPELINE_RULES, StageTracker

    cfg = load_config("debug", ["pipeline.collect_steps=20"])
    tracker = StageTracker(tmp_path / "pipeline.json", to_dict(cfg), "pipeline", rules=PIPELINE_RULES)
    tracker.done = ["collect", "annotate", "distill", "explore"]
    tracker.save()
    more = load_config("debug", ["pipeline.collect_steps=20", "distill.epochs=60", "agent.threads=3"])
    assert StageTracker(tmp_path / "pipeline.json", to_dict(more), "pipeline", rules=PIPELINE_RULES).done == [
        "collect", "annotate"]
    fewer = load_config("debug", ["pipeline.collect_steps=10"])
    with pytest.raises(ConfigError) as caught:
        StageTracker(tmp_path / "pipeline.json", to_dict(fewer), "pipeline", rules=PIPELINE_RULES)
    assert str(caught.value) == (f"{tmp_path} holds a pipeline with other settings (pipeline.collect_steps: 20 -> 10; "
                                 "pipeline.collect_steps can only grow); re-run it with the same ones or choose a new "
                                 "--run-dir")


# -- errors carry their fix --------------------------------------------------------------------------
def test_an_error_keeps_its_fix_apart_and_prints_both_on_one_line():
    err = ConfigError("x.yaml is not valid YAML", fix="restore it")
    assert (err.problem, err.fix, str(err)) == ("x.yaml is not valid YAML", "restore it",
                                                "x.yaml is not valid YAML; restore it")
    assert str(SenseiError("no fix known")) == "no fix known" and SenseiError("no fix known").fix is None


def test_a_damaged_config_yaml_warns_with_the_problem_and_without_the_restore_hint(tmp_path, capsys):
    from sensei.run import TrainingRun

    TrainingRun(_cfg(8), tmp_path).run()
    (tmp_path / "config.yaml").write_text("env: [unclosed\n")
    TrainingRun(_cfg(16), tmp_path).run()
    err = capsys.readouterr().err
    assert "is not valid YAML" in err and "the checkpoint's config is used" in err
    assert "restore it" not in err


# -- schedules ---------------------------------------------------------------------------------------
def test_every_counts_from_its_start_after_the_step_it_was_due_at_or_on_its_grid():
    log = Every(20, start=63)  # resumed at step 63, three envs
    assert [s for s in range(66, 151, 3) if log(s)] == [84, 105, 126, 147]
    grid = Every(40, start=63, anchored=True)
    assert [s for s in range(66, 151, 3) if grid(s)] == [105, 144]
    assert not any(Every(0)(s) for s in range(100))


def test_ratio_gives_the_updates_due_after_prefill():
    train = Ratio(16, per=64, start=80)
    assert train(79, 0) == 0 and train(80, 0) == 0
    assert train(400, 0) == int((400 - 80) * 16 / 64) and train(400, 80) == 0
