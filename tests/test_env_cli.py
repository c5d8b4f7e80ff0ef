"""`sensei envs` and `sensei env-check` through sensei.cli.main."""

import re

import pytest
from PIL import Image

from sensei.cli import main

pytest.importorskip("minigrid")


def test_envs_lists_minigrid_ids(capsys):
    assert main(["envs"]) == 0
    out = capsys.readouterr().out
    for env_id in ("minigrid:DoorKey-5x5", "minigrid:KeyCorridorS4R3", "gym:CartPole-v1"):
        assert env_id in out
    assert "Discrete(6)" in out


def test_env_check_writes_pngs_and_prints_speed(tmp_path, capsys):
    out_dir = tmp_path / "frames"
    assert main(["env-check", "minigrid:DoorKey-5x5", "--steps", "50", "--out", str(out_dir),
                 "--seed", "1"]) == 0
    out = capsys.readouterr().out
    speed = re.search(r"steps/s\s*│\s*(\d+)", out)
    assert speed and int(speed.group(1)) > 0
    assert "at_door_with_key" in out
    images = sorted(out_dir.glob("*_image.png"))
    frames = sorted(out_dir.glob("*_main.png"))
    assert len(images) >= 2 and len(images) == len(frames)
    assert images[0].name.startswith("000000_start")
    assert Image.open(images[0]).size == (64, 64)
    assert Image.open(frames[0]).size == (112, 112)


def test_env_check_without_out_saves_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["env-check", "gym:FrozenLake-v1", "--steps", "10"]) == 0
    assert list(tmp_path.iterdir()) == []
    assert "steps/s" in capsys.readouterr().out


@pytest.mark.parametrize("env_id,message", [
    ("minigrid:DoorKey-5x6", "did you mean"),
    ("minigird:DoorKey-5x5", "unknown env family"),
    ("DoorKey-5x5", "family:name"),
    ("gym:NoSuchEnv-v0", "no gymnasium env"),
])
def test_bad_env_ids_exit_2_with_one_line(env_id, message, capsys):
    assert main(["env-check", env_id, "--steps", "5"]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sensei: error:") and message in lines[0]
    assert "Traceback" not in captured.err
