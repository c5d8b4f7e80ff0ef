"""The corruption matrix: each kind of run-folder file x truncate / garble / empty / delete.

After the damage the natural next command runs (resume the training, extend the annotation, distill,
explore). It must either recover (exit 0; what the checkpoint counts is still there) or fail with
one line naming the file and the fix; never a traceback. ``sensei doctor --fix`` then makes the
folder usable again.
"""

import shutil

import pytest

pytest.importorskip("minigrid")

from fake_vlm_server import make_run  # noqa: E402
from reliability_helpers import ENV, QUICK_FLAGS, TRACEBACK, assert_consistent, cli, error_line, garble  # noqa: E402
from sensei import paths  # noqa: E402
from sensei.config import load_config, save_config  # noqa: E402
from sensei.rundir import RunFolder  # noqa: E402

MODES = ("truncate", "garble", "empty", "delete")
TRAIN = ["--behavior", "p2e", *QUICK_FLAGS, "--set", "run.checkpoint_every=16", "--set", "replay.chunk=8"]


def outcome(rc, err, damaged) -> str:
    """'recovered' (exit 0) or 'clean error' (one line naming the damaged file); anything else fails."""
    assert rc != TRACEBACK, err
    if rc == 0:
        return "recovered"
    error_line(rc, err, damaged.name)
    return "clean error"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A run folder at step 32 with two checkpoints, chunks, logs; each test damages a copy."""
    from sensei.cli import main

    run_dir = tmp_path_factory.mktemp("trained") / "run"
    assert main(["train", "--run-dir", str(run_dir), *TRAIN, "--steps", "32"]) == 0
    assert (run_dir / paths.PREVIOUS_CHECKPOINT_FILE).exists()
    return run_dir


def _copy(src, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(src, dst)
    return dst


def _resume(run_dir, capsys, steps=40):
    return cli(["train", "--run-dir", run_dir, *TRAIN, "--steps", steps], capsys)


FIRST_CHUNK = "first chunk"
RUN_FILES = [paths.CHECKPOINT_FILE, paths.PREVIOUS_CHECKPOINT_FILE, "config.yaml", "run.json", "metrics.jsonl",
             "episodes.jsonl", FIRST_CHUNK]


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("name", RUN_FILES)
def test_a_damaged_run_file_then_resume(trained, tmp_path, capsys, name, mode):
    from sensei.data.chunks import list_chunks

    run_dir = _copy(trained, tmp_path)
    damaged = list_chunks(run_dir)[0] if name == FIRST_CHUNK else run_dir / name
    garble(damaged, mode)
    rc, out, err = _resume(run_dir, capsys)
    result = outcome(rc, err, damaged)
    if name == FIRST_CHUNK and mode != "delete":
        # Resuming reads only the training keys: damage elsewhere (the frames) is found by doctor.
        assert result == "recovered" or "doctor" in err
        rc, out, err = cli(["doctor", run_dir], capsys)
        assert rc == 1 and damaged.name in out, out + err
        rc, out, err = cli(["doctor", run_dir, "--fix"], capsys)
        assert rc == 0 and "fixed" in out, out + err
        rc, out, err = _resume(run_dir, capsys, steps=48)
        assert rc == 0 and "missing" in err, err  # resumes without the quarantined chunk, and says so
        assert (run_dir / "quarantine" / damaged.relative_to(run_dir)).exists()
        return
    assert result == "recovered", err
    assert RunFolder(run_dir).counters()["env_steps"] == 40
    if name in (paths.CHECKPOINT_FILE, paths.PREVIOUS_CHECKPOINT_FILE, "config.yaml", "run.json"):
        assert_consistent(run_dir, 40)  # nothing the checkpoint counts was lost
        assert (name != paths.CHECKPOINT_FILE) or "previous.pt" in err  # the fallback says so
    if name == "config.yaml" and mode != "delete":
        assert "config.yaml" in err  # a warning names it; it was written again
    assert cli(["doctor", run_dir], capsys)[0] == 0


def test_both_checkpoints_damaged_is_one_line_and_doctor_restarts_the_run(trained, tmp_path, capsys):
    run_dir = _copy(trained, tmp_path)
    garble(run_dir / paths.CHECKPOINT_FILE, "truncate")
    garble(run_dir / paths.PREVIOUS_CHECKPOINT_FILE, "garble")
    rc, _, err = _resume(run_dir, capsys)
    error_line(rc, err, "previous.pt", "doctor")
    rc, out, _ = cli(["doctor", run_dir], capsys)
    assert rc == 1 and "latest.pt" in out and "previous.pt" in out
    assert cli(["doctor", run_dir, "--fix"], capsys)[0] == 0
    rc, _, err = _resume(run_dir, capsys, steps=16)
    assert rc == 0, err
    assert_consistent(run_dir, 16)  # restarted from step 0: the old replay and logs were dropped


@pytest.fixture(scope="module")
def annotated(tmp_path_factory):
    """A collected-looking run folder (config.yaml, replay) with 30 oracle labels and a distilled R_psi."""
    from sensei.cli import main

    run_dir = tmp_path_factory.mktemp("annotated") / "run"
    make_run(run_dir, episodes=4)
    save_config(load_config("default", [f"env.id={ENV}"]), run_dir / "config.yaml")
    assert main(["annotate", str(run_dir), "--annotator", "oracle", "--pairs", "30", "--no-progress"]) == 0
    assert main(["distill", str(run_dir), "--epochs", "1", "--no-progress"]) == 0
    return run_dir


ANNOTATION_FILES = ["annotations/oracle/labels.sqlite", "replay/stream0/000001.npz", "config.yaml"]


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("name", ANNOTATION_FILES)
def test_a_damaged_file_then_annotate_more_and_distill(annotated, tmp_path, capsys, name, mode):
    run_dir = _copy(annotated, tmp_path)
    damaged = run_dir / name
    garble(damaged, mode)
    rc, _, err = cli(["annotate", run_dir, "--annotator", "oracle", "--pairs", 40, "--no-progress"], capsys)
    if outcome(rc, err, damaged) == "clean error":
        return
    rc, _, err = cli(["distill", run_dir, "--out", run_dir / "motif2", "--epochs", 1, "--no-progress"], capsys)
    outcome(rc, err, damaged)


MOTIF_FILES = ["motif/metadata.json", "motif/model.safetensors", "motif/state.pt"]


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("name", MOTIF_FILES)
def test_a_damaged_reward_model_then_distill_or_explore(annotated, tmp_path, capsys, name, mode):
    run_dir = _copy(annotated, tmp_path)
    damaged = run_dir / name
    garble(damaged, mode)
    if name != "motif/state.pt":  # the reward model itself is damaged: explore refuses it in one line
        rc, _, err = cli(["explore", "--motif", run_dir / "motif", "--run-dir", tmp_path / "explore", *QUICK_FLAGS,
                          "--steps", 0], capsys)
        error_line(rc, err, "motif")
    rc, _, err = cli(["distill", run_dir, "--epochs", 2, "--no-progress"], capsys)
    outcome(rc, err, damaged)
