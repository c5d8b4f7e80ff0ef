"""SENSEI's offset-free default switch, variants that resolve without lying, SwitchWatch's band."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import torch

from sensei.agent.behaviors import ExplorationReward, SwitchWatch
from sensei.cli.args import add_config_arguments, config_from_args
from sensei.config import Config, from_dict, load_config, read_config, save_config, to_dict
from sensei.config.variants import VARIANTS, resolve_variant, variant_values
from sensei.phases import finetune_config
from sensei.utils import read_jsonl

PAPER = {"behavior.r_dis": "variance", "behavior.switch_on": "reward", "behavior.threshold": "quantile",
         "behavior.continuation": "probability", "motif.normalize": True, "motif.clip": None}


def _values(cfg: Config, keys=PAPER) -> dict:
    return {k: v for k, v in variant_values(cfg).items() if k in keys}


# -- variants resolve without lying -----------------------------------------------------------------
def test_variant_set_on_a_resolved_base_re_resolves_every_following_key():
    cfg = load_config([], ["behavior.variant=paper"], base=load_config(["debug"]))
    assert _values(cfg) == PAPER
    assert _values(resolve_variant(cfg)) == PAPER and resolve_variant(cfg).behavior.threshold == "quantile"


def test_saved_config_keeps_the_variant_as_the_truth_and_says_what_it_resolves_to(tmp_path):
    cfg = load_config("debug", ["behavior.name=sensei", "behavior.r_dis=variance"])  # one key set explicitly
    save_config(cfg, tmp_path / "config.yaml")
    text = (tmp_path / "config.yaml").read_text()
    assert text.startswith("# behavior.variant=offset_free: ") and "behavior.threshold=standardized" in text
    assert "set explicitly: behavior.r_dis=variance" in text
    loaded = read_config(tmp_path / "config.yaml")
    authors = load_config([], ["behavior.variant=authors"], base=loaded)
    values = variant_values(authors)
    assert values["behavior.threshold"] == "scale" and values["behavior.switch_on"] == "return"
    assert values["behavior.r_dis"] == "variance"  # explicit: stays


def test_finetune_with_another_variant_re_resolves_the_continuation():
    source = load_config("debug", ["behavior.name=sensei", "behavior.variant=authors"])
    cfg = finetune_config(source, "reward", 100, False, ["behavior.variant=paper"])
    assert variant_values(cfg)["behavior.continuation"] == "probability"


def test_a_config_of_the_old_form_follows_its_variant_once_loaded():
    # Written before variant keys were stored as null: every key filled in place.
    old = to_dict(load_config("debug", ["behavior.variant=authors"]))
    old["behavior"].update({"r_dis": "std", "switch_on": "return", "threshold": "scale", "continuation": "mode"})
    old["motif"].update({"normalize": False, "clip": 100.0})
    old["motif"].pop("center")
    cfg = from_dict(old)
    assert cfg.behavior.threshold is None and variant_values(cfg)["behavior.threshold"] == "scale"
    assert variant_values(load_config([], ["behavior.variant=paper"], base=cfg))["behavior.threshold"] == "quantile"


def test_changed_variant_is_a_changed_config_but_null_vs_its_value_is_not():
    from sensei.config import changed_keys

    base = load_config("debug", ["behavior.variant=authors"])
    same = load_config("debug", ["behavior.variant=authors", "behavior.threshold=scale"])
    assert changed_keys(base, same) == []
    assert "behavior.threshold" in changed_keys(base, load_config("debug", ["behavior.variant=paper"]))


def test_a_command_default_does_not_freeze_the_preset_sizes():
    parser = argparse.ArgumentParser()
    add_config_arguments(parser)
    args = parser.parse_args(["--preset", "keychest"])
    cfg = config_from_args(args, defaults={"agent.size": "debug", "agent.batch_size": 4})
    assert (cfg.agent.size, cfg.agent.deter, cfg.agent.units, cfg.agent.cnn_depth) == ("S", 512, 512, 32)
    assert cfg.agent.batch_size == 4  # a default the preset does not set stays
    # An explicit size key stays through a later change of agent.size.
    cfg = load_config("debug", ["agent.deter=96", "agent.size=tiny"])
    assert (cfg.agent.deter, cfg.agent.units) == (96, 256)
    # A resolved base whose size changes refills the sizes it had filled.
    cfg = load_config([], ["agent.size=tiny"], base=load_config("debug"))
    assert (cfg.agent.deter, cfg.agent.cnn_depth) == (256, 16)


def test_every_variant_decides_every_key():
    keys = {tuple(sorted(table)) for table in VARIANTS.values()}
    assert len(keys) == 1 and "motif.center" in next(iter(keys))


# -- the early phase ---------------------------------------------------------------------------------
def _explorer(**kw) -> ExplorationReward:
    cfg = resolve_variant(load_config("debug", ["behavior.name=sensei", *[f"behavior.{k}={v}" for k, v in kw.items()]]))
    explorer = ExplorationReward(cfg.behavior)
    explorer.reference_spread = 1.0
    return explorer


def _batch(r_sem: torch.Tensor) -> tuple[dict, dict]:
    rewards = {"r_sem": r_sem, "r_dis": torch.rand_like(r_sem)}
    returns = {"r_sem": (r_sem.cumsum(0), r_sem), "r_dis": (r_sem, r_sem)}
    return rewards, returns


def test_explore_mode_until_the_r_sem_head_has_spread_out():
    assert _explorer().cfg.min_spread == 0.0  # off by default: the standardised switch ranks from the start
    explorer = _explorer(min_spread=0.05)
    flat = torch.full((15, 64), 0.3) + 1e-4 * torch.randn(15, 64)  # a head that still predicts one value
    _, metrics = explorer.weights(*_batch(flat))
    assert float(metrics["sensei/explore_fraction"]) == 1.0 and float(metrics["sensei/early_explore"]) == 1.0
    assert float(metrics["sensei/r_sem_spread"]) < 1e-3
    spread = torch.randn(15, 64)  # std 1 = R_psi's: the head has learnt
    fractions = [float(explorer.weights(*_batch(torch.randn(15, 64)))[1]["sensei/explore_fraction"])
                 for _ in range(50)]
    assert float(explorer.weights(*_batch(spread))[1]["sensei/early_explore"]) == 0.0
    assert 0.05 <= np.mean(fractions[-20:]) <= 0.2  # about 1 - k = 0.1
    off = _explorer(min_spread=0.0)
    assert "sensei/early_explore" not in off.weights(*_batch(flat))[1]


def test_the_standardized_threshold_follows_a_drifting_head_where_the_raw_quantile_ema_lags():
    """The measured early regime: the head's level drifts by 1e-3 per update while its spread across
    states is 1e-4. An EMA (0.99) of the raw quantile lags ~0.1 behind the level (99 x the drift), so
    every state falls on one side of it; in the batch's standardised frame the estimate cannot lag."""
    torch.manual_seed(0)
    batches = [-1e-3 * i + 1e-4 * torch.randn(15, 64) for i in range(150)]
    shares = {}
    for threshold in ("quantile", "standardized"):
        explorer = _explorer(threshold=threshold)
        shares[threshold] = np.array([float(explorer.weights(*_batch(b))[1]["sensei/explore_fraction"])
                                      for b in batches])
    assert shares["quantile"][50:].max() == 0.0  # the lagging EMA sits above every state: all "go"
    assert np.all(np.abs(shares["standardized"][50:] - 0.1) < 0.05)  # about 1 - k in every batch
    flat = _explorer(threshold="standardized")  # the zero-initialised head: no spread, all "explore"
    assert float(flat.weights(*_batch(torch.zeros(15, 64)))[1]["sensei/explore_fraction"]) == 1.0
    assert not bool(flat.threshold.initialised)  # and the estimate is not seeded by it


# -- SwitchWatch's band -------------------------------------------------------------------------------
def _record(fraction, **extra):
    return {"train/expl/sensei/explore_fraction": fraction, **{f"train/expl/sensei/{k}": v for k, v in extra.items()}}


def test_switch_watch_warns_when_the_share_sits_far_from_one_minus_k():
    watch = SwitchWatch("quantile", patience=3, quantile=0.9)  # band [5%, 40%]
    for fraction in (0.95, 0.9, 0.1, 0.95, 0.9):
        assert watch.check(_record(fraction)) is None
    text = watch.check(_record(0.97))
    assert text is not None and "97%" in text and "1-k = 10%" in text and "quantile_ema" in text
    assert watch.check(_record(0.97)) is None  # once


def test_switch_watch_names_the_early_phase():
    watch = SwitchWatch("quantile", patience=2, quantile=0.75)
    watch.check(_record(1.0, early_explore=1.0, r_sem_spread=1e-4, r_sem_spread_ratio=1e-4))
    text = watch.check(_record(1.0, early_explore=1.0, r_sem_spread=1e-4, r_sem_spread_ratio=1e-4))
    assert "'explore' mode" in text and "behavior.min_spread" in text and "early phase" in text


# -- offset invariance -------------------------------------------------------------------------------
def _shifted_reward_models(root, offsets):
    """One R_psi distilled on nothing, and copies of it whose output (and training-set mean) is shifted:
    what another solution of the same Bradley-Terry problem would be."""
    from sensei.motif import RewardNet, save_reward_model
    from sensei.motif.model import Architecture

    torch.manual_seed(0)
    net = RewardNet(Architecture(input_size=(80, 80), channels_max=8))
    folders = {}
    for offset in offsets:
        shifted = RewardNet(Architecture(input_size=(80, 80), channels_max=8))
        shifted.load_state_dict(net.state_dict())
        with torch.no_grad():
            shifted.head[-1].bias.add_(offset)
        folders[offset] = root / f"motif{offset:+g}"
        save_reward_model(folders[offset], shifted, {"env": "minigrid:DoorKey-5x5", "train_view": "main",
                                                     "reward_stats": {"mean": 0.1 + offset, "std": 0.5,
                                                                      "quantiles": {}}})
    return folders


def test_a_shifted_r_psi_stores_the_same_r_sem_and_switches_alike_under_offset_free_only(tmp_path):
    """offset_free centres R_psi on its training-set mean, so a +10 and a -10 R_psi store the same r_sem
    (to float32 rounding) and the runs switch alike; the authors' raw R_psi stores the offset itself."""
    from sensei.data.reader import iter_chunks
    from sensei.run import TrainingRun

    folders = _shifted_reward_models(tmp_path, (10.0, -10.0))
    stored, shares = {}, {}
    for variant in ("offset_free", "authors"):
        for offset, folder in folders.items():
            cfg = load_config("debug", ["env.id=minigrid:DoorKey-5x5", "env.max_steps=50", "behavior.name=sensei",
                                        f"behavior.variant={variant}", "behavior.min_spread=0", "run.steps=192",
                                        "run.prefill=64", "run.log_every=64", "agent.train_ratio=16",
                                        "run.progress=false", f"motif.checkpoint={folder}", "agent.device=cpu"])
            run_dir = tmp_path / f"{variant}{offset:+g}"
            TrainingRun(cfg, run_dir).run()
            # one env, one stream: its chunks in order
            chunks = iter_chunks(run_dir, keys=("r_sem",))
            stored[variant, offset] = np.concatenate([c.values["r_sem"] for c in chunks])
            records = read_jsonl(run_dir / "metrics.jsonl")
            shares[variant, offset] = [r["train/expl/sensei/explore_fraction"] for r in records
                                       if "train/expl/sensei/explore_fraction" in r]
    np.testing.assert_allclose(stored["offset_free", 10.0], stored["offset_free", -10.0], atol=1e-4)
    assert len(shares["offset_free", 10.0]) >= 2
    np.testing.assert_allclose(shares["offset_free", 10.0], shares["offset_free", -10.0], atol=0.02)
    np.testing.assert_allclose(stored["authors", 10.0] - stored["authors", -10.0], 20.0, atol=1e-3)


def test_the_switch_is_offset_free_under_the_default_and_offset_driven_under_authors():
    """Synthetic imagined batches shifted by +-10 per step (returns by +-10 / (1 - discount)): the
    quantile switch sees the same states as interesting; the authors' threshold max(1, P90 - P5) of
    the return is a spread, so the raw level decides (+10: all "explore", -10: all "go")."""
    torch.manual_seed(0)
    batches = [torch.randn(15, 64) for _ in range(30)]
    shares = {}
    for variant in ("offset_free", "authors"):
        for offset in (10.0, -10.0):
            cfg = resolve_variant(load_config("debug", ["behavior.name=sensei", f"behavior.variant={variant}"]))
            explorer = ExplorationReward(cfg.behavior)
            explorer.reference_spread = 1.0
            out = []
            for r in batches:
                rewards = {"r_sem": r + offset, "r_dis": torch.rand_like(r)}
                ret = r.flip(0).cumsum(0).flip(0) + offset / (1 - 0.997)
                returns = {"r_sem": (ret, ret), "r_dis": (r, r)}
                out.append(float(explorer.weights(rewards, returns)[1]["sensei/explore_fraction"]))
            shares[variant, offset] = np.array(out)
    np.testing.assert_allclose(shares["offset_free", 10.0], shares["offset_free", -10.0], atol=1e-6)
    assert 0.05 <= shares["offset_free", 10.0][-10:].mean() <= 0.2
    assert shares["authors", 10.0].min() == 1.0 and shares["authors", -10.0].max() == 0.0


# -- the reproduction's two switches as two methods -----------------------------------------------------
def test_a_labelled_method_runs_its_behaviour_with_its_overrides_and_every_stage_gets_the_seed(tmp_path):
    from sensei.experiment.spec import load_spec
    from sensei.experiment.tasks import build_tasks

    (tmp_path / "e.yaml").write_text(
        "envs: [minigrid:DoorKey-5x5]\nmethods: [sensei, sensei@authors, p2e]\nseeds: [0, 3]\nsteps: 100\n"
        "presets: [debug]\nmethod_overrides: {sensei@authors: [behavior.variant=authors]}\n")
    tasks = {t.id: t for t in build_tasks(load_spec(tmp_path / "e.yaml"), tmp_path / "out")}
    authors = tasks["minigrid:DoorKey-5x5/base/explore/sensei@authors-s3"].steps[-1].kwargs
    default = tasks["minigrid:DoorKey-5x5/base/explore/sensei-s3"].steps[-1].kwargs
    assert authors["behavior"] == default["behavior"] == "sensei"
    assert authors["cfg"]["behavior"]["variant"] == "authors" and default["cfg"]["behavior"]["variant"] == "offset_free"
    distill = tasks["minigrid:DoorKey-5x5/shared-s3"].steps[-1]
    assert distill.kwargs["overrides"]["distill.seed"] == 3
    with pytest.raises(Exception, match="BEHAVIOR@LABEL"):
        (tmp_path / "bad.yaml").write_text("envs: [minigrid:DoorKey-5x5]\nmethods: [senssei@x]\nsteps: 100\n")
        load_spec(tmp_path / "bad.yaml")
