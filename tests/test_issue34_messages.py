"""The last tracebacks and misleading lines (issue 34, items 10, 13-16, 18): each a test that failed before."""

import errno
import io
import json
import time

import pytest

from sensei.cli import main
from sensei.errors import EnvError, SenseiError, StorageError

PROBE_ENV = '''
import warnings

import gymnasium as gym
import numpy as np


class Probe(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, render_mode="rgb_array"):
        self.action_space = gym.spaces.Discrete(2)
        self.observation_space = gym.spaces.Box(0, 1, (2,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        warnings.warn("the probe env warns on reset")
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), 0.0, False, False, {}

    def render(self):
        return np.zeros((16, 16, 3), np.uint8)


gym.register("GemDoor-v0", entry_point=Probe, max_episode_steps=20)
'''


@pytest.fixture
def probe_module(tmp_path, monkeypatch):
    (tmp_path / "probe34.py").write_text(PROBE_ENV)
    monkeypatch.syspath_prepend(str(tmp_path))
    return "probe34"


def test_did_you_mean_keeps_the_module_and_an_unknown_id_suggests_the_module_form(probe_module):
    from sensei.envs import make_env

    with pytest.raises(EnvError) as caught:
        make_env(f"gym:{probe_module}:GemDor-v0")
    assert f"did you mean 'gym:{probe_module}:GemDoor-v0'" in str(caught.value)
    with pytest.raises(EnvError) as caught:
        make_env("gym:NoSuchThing-v0")
    assert "gym:MODULE:ID" in str(caught.value) and "PYTHONPATH" in str(caught.value)
    with pytest.raises(EnvError) as caught:
        make_env("gym:not_a_module_34:X-v0")
    assert "PYTHONPATH" in str(caught.value)


def test_a_library_warning_is_one_sensei_line(probe_module, capsys):
    assert main(["env-check", f"gym:{probe_module}:GemDoor-v0", "--steps", "3"]) == 0
    err = capsys.readouterr().err
    assert "sensei: warning: the probe env warns on reset" in err
    assert "warnings.warn(" not in err and "UserWarning" not in err


def test_a_run_json_with_wrong_types_is_one_line_and_doctor_finds_it(tmp_path, capsys):
    from sensei.rundir import RunFolder

    (tmp_path / "run.json").write_text(json.dumps({"kind": "train", "replay_sources": 5}))
    with pytest.raises(SenseiError) as caught:
        RunFolder(tmp_path).read_info()
    message = str(caught.value)
    assert str(tmp_path / "run.json") in message and "'replay_sources' must be list" in message
    assert "sensei doctor" in message
    (tmp_path / "run.json").write_text(json.dumps({"kind": "train", "replay_sources": [1]}))
    with pytest.raises(SenseiError, match="list of paths"):
        RunFolder(tmp_path).read_info()
    capsys.readouterr()
    main(["doctor", str(tmp_path)])
    out = capsys.readouterr()
    assert "not a valid run manifest" in out.out + out.err
    assert main(["doctor", str(tmp_path), "--fix"]) in (0, 1)
    assert not (tmp_path / "run.json").exists() and (tmp_path / "quarantine").is_dir()


def test_a_full_disk_while_r_psi_is_exported_is_one_line_naming_the_file(tmp_path, monkeypatch):
    from safetensors import SafetensorError

    import sensei.motif.model as model

    def full(*args, **kwargs):
        raise SafetensorError('Error while serializing: IoError(Os { code: 28, kind: StorageFull, '
                              'message: "No space left on device" })')

    monkeypatch.setattr(model, "save_file", full)
    net = model.RewardNet(model.Architecture(input_size=(16, 16), channels_max=8))
    with pytest.raises(StorageError) as caught:
        model.save_reward_model(tmp_path / "motif", net, {})
    assert str(tmp_path / "motif" / model.WEIGHTS_FILE) in str(caught.value)
    assert "no space left on device" in str(caught.value)


def test_a_full_disk_under_a_jsonl_log_or_a_picture_names_the_file(tmp_path):
    from sensei.report.plots import pyplot, save_figure
    from sensei.utils import JsonlWriter

    class FullFile(io.StringIO):
        def write(self, text):
            raise OSError(errno.ENOSPC, "No space left on device")

    log = JsonlWriter(tmp_path / "metrics.jsonl")
    log._fh.close()
    log._fh = FullFile()
    with pytest.raises(StorageError, match="metrics.jsonl: no space left"):
        log.write({"a": 1})
    fig = pyplot().figure()

    def full_savefig(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    fig.savefig = full_savefig
    with pytest.raises(StorageError, match="plot.png: no space left"):
        save_figure(fig, tmp_path / "plot.png")


def test_distill_on_a_damaged_store_names_labels_not_job(tmp_path, capsys):
    from fake_vlm_server import make_run

    make_run(tmp_path, episodes=2)
    store = tmp_path / "annotations" / "x" / "labels.sqlite"
    store.parent.mkdir(parents=True)
    store.write_bytes(b"this is not sqlite" * 100)
    assert main(["distill", str(tmp_path), "--epochs", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--labels" in err and "--job" not in err


def test_motif_given_the_run_that_holds_it_suggests_run_motif(tmp_path, capsys):
    run = tmp_path / "collect"
    (run / "motif").mkdir(parents=True)
    (run / "motif" / "metadata.json").write_text("{}")
    assert main(["explore", "--env", "gym:CartPole-v1", "--motif", str(run), "--run-dir", str(tmp_path / "x"),
                 "--preset", "debug", "--steps", "10"]) == 2
    assert f"pass --motif {run / 'motif'}" in capsys.readouterr().err


def test_without_a_terminal_progress_is_a_plain_line_every_few_seconds(monkeypatch):
    from rich.console import Console

    from sensei.progress import ProgressBar

    monkeypatch.setenv("SENSEI_PROGRESS_EVERY", "0.1")
    out = io.StringIO()
    bar = ProgressBar(10, "collect", console=Console(file=out, width=200), fields={"status": "ups 0.5"})
    bar.update(completed=4)
    time.sleep(0.35)
    bar.close()
    lines = out.getvalue().splitlines()
    assert len(lines) >= 3  # at least two periodic lines and the last one
    assert all(line.startswith("collect: 4/10 (40%) elapsed ") and " eta " in line and line.endswith("ups 0.5")
               for line in lines)
    quiet = io.StringIO()
    ProgressBar(10, "fast", console=Console(file=quiet)).close()  # a command that ends at once prints nothing
    assert quiet.getvalue() == ""
