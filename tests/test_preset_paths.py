"""A preset resolves to the same config through every command (issue 25, item 1)."""

from __future__ import annotations

import argparse

import pytest

from sensei.cli.args import add_config_arguments, config_from_args
from sensei.cli.stages import PIPELINE_DEFAULTS
from sensei.config import PRESETS, load_config, to_dict


def _args(preset: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_config_arguments(parser)
    return parser.parse_args(["--preset", preset])


@pytest.mark.parametrize("preset", ["keychest", "demo", "tiny", "cpu", "keyroom-tiny"])
def test_pipeline_demo_experiment_config_and_api_agree_on_the_agent(preset):
    from sensei.experiment.spec import ExperimentSpec
    from sensei.experiment.tasks import build_tasks

    api = to_dict(load_config(preset))["agent"]
    config_cmd = to_dict(config_from_args(_args(preset)))["agent"]
    pipeline_cmd = to_dict(config_from_args(_args(preset), defaults=PIPELINE_DEFAULTS))["agent"]
    spec = ExperimentSpec(envs=[PRESETS[preset].get("env.id", "minigrid:DoorKey-5x5")], methods=["p2e"], steps=10,
                          presets=[preset])
    experiment = build_tasks(spec, "/tmp/unused")[0].steps[-1].kwargs["cfg"]["agent"]
    experiment["threads"] = api["threads"]  # the experiment sets its trial's thread count
    assert api == config_cmd == pipeline_cmd == experiment


def test_a_demo_folder_config_is_the_pipeline_demo_config():
    demo = load_config(["demo"], ["run.progress=false", "annotate.progress=false"])
    pipeline = config_from_args(_args("demo"), {"run.progress": False, "annotate.progress": False},
                                defaults=PIPELINE_DEFAULTS)
    assert to_dict(demo) == to_dict(pipeline)
