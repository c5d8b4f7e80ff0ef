import pytest
import yaml

from sensei.config import PRESETS, SIZES, Config, load_config, read_config, save_config, to_dict
from sensei.errors import ConfigError


def test_size_preset_fills_dimensions_unless_overridden():
    cfg = load_config("default", ["agent.size=S", "agent.units=300"])
    assert cfg.agent.deter == SIZES["S"]["deter"] == 512
    assert cfg.agent.cnn_depth == 32
    assert cfg.agent.units == 300


def test_sizes_follow_agent_size_without_hidden_state():
    # Every config is filled (no "unresolved" state), and nothing is kept outside its fields: a size at
    # the old agent.size's value follows a new agent.size, one set to another value stays.
    assert Config().agent.deter == SIZES["debug"]["deter"]
    cfg = load_config("debug", ["agent.units=300"])
    changed = load_config([], ["agent.size=S"], base=cfg)
    assert (changed.agent.deter, changed.agent.layers, changed.agent.units) == (512, 2, 300)
    assert not [k for obj in (changed, changed.agent) for k in vars(obj) if k.startswith("_")]
    reread = read_config_text(to_dict(cfg))
    assert load_config([], ["agent.size=tiny"], base=reread).agent.deter == SIZES["tiny"]["deter"]
    assert load_config([], ["agent.deter=null"], base=changed).agent.deter == 512  # null: the size's
    written = read_config_text({"agent": {"deter": 64, "size": "tiny"}})  # a file's explicit size, in any order
    assert (written.agent.deter, written.agent.units) == (64, 256)


def read_config_text(data):
    from sensei.config import from_dict

    return from_dict(yaml.safe_load(yaml.safe_dump(data)))


def test_overrides_are_typed():
    cfg = load_config("debug", ["agent.model_lr=1e-5", "env.num_envs=3", "env.parallel=true",
                                "env.max_steps=null", "env.kwargs.foo=2"])
    assert cfg.agent.model_lr == 1e-5 and isinstance(cfg.agent.model_lr, float)
    assert cfg.env.num_envs == 3 and cfg.env.parallel is True
    assert cfg.env.max_steps is None
    assert cfg.env.kwargs == {"foo": 2}


@pytest.mark.parametrize("override, message", [
    ("agent.sise=tiny", "did you mean 'agent.size'"),
    ("behaviour.name=p2e", "did you mean 'behavior.name'"),
    ("agent.deter=abc", "agent.deter: expected an integer"),
    ("agent.size=XL", "is not one of"),
    ("env.parallel=maybe", "expected true or false"),
    ("agentsize", "must look like section.key=value"),
    ("behavior.quantile=1.5", "behavior.quantile must lie in (0, 1)"),
])
def test_bad_overrides_name_the_fix(override, message):
    with pytest.raises(ConfigError) as err:
        load_config("default", [override])
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_unknown_preset():
    with pytest.raises(ConfigError, match="did you mean 'keyroom'"):
        load_config("keyrom")


def test_presets_resolve_and_yaml_round_trip(tmp_path):
    for name in PRESETS:
        cfg = load_config(name)
        save_config(cfg, tmp_path / f"{name}.yaml")
        again = read_config(tmp_path / f"{name}.yaml")
        assert to_dict(again) == to_dict(cfg)
        assert yaml.safe_load((tmp_path / f"{name}.yaml").read_text())["agent"]["deter"] is not None


def test_paper_hyperparameters_in_presets():
    keychest = load_config("keychest")
    assert (keychest.behavior.alpha_explore, keychest.behavior.beta_go, keychest.behavior.quantile) == (0.25, 0.05, 0.9)
    keyroom = load_config("keyroom")
    assert (keyroom.behavior.alpha_explore, keyroom.behavior.beta_go) == (0.3, 0.1)
    assert keyroom.agent.deter == 512 and keyroom.agent.train_ratio == 512
    assert (keyroom.env.max_steps, keychest.env.max_steps) == (600, 800)
    assert keyroom.motif.clip == keychest.motif.clip == 100.0  # the authors' MiniHack R_psi clip


def test_variant_fills_every_key_left_unset_and_keeps_the_ones_set():
    from sensei.config.variants import resolve_variant

    cfg = load_config("debug")
    assert cfg.behavior.variant == "offset_free" and cfg.behavior.threshold is None  # stored as given: follows
    default = resolve_variant(cfg)
    assert (default.behavior.r_dis, default.behavior.switch_on, default.behavior.threshold,
            default.behavior.continuation, default.motif.normalize, default.motif.center, default.motif.clip) == (
        "std", "reward", "standardized", "mode", False, True, 100.0)
    authors = resolve_variant(load_config("debug", ["behavior.variant=authors"]))
    assert (authors.behavior.r_dis, authors.behavior.switch_on, authors.behavior.threshold,
            authors.behavior.continuation, authors.motif.normalize, authors.motif.center, authors.motif.clip) == (
        "std", "return", "scale", "mode", False, False, 100.0)
    paper = resolve_variant(load_config("debug", ["behavior.variant=paper"]))
    assert (paper.behavior.r_dis, paper.behavior.switch_on, paper.behavior.threshold,
            paper.behavior.continuation, paper.motif.normalize, paper.motif.clip) == (
        "variance", "reward", "quantile", "probability", True, None)
    mixed = resolve_variant(load_config("debug", ["behavior.variant=paper", "behavior.r_dis=std", "motif.clip=5"]))
    assert (mixed.behavior.r_dis, mixed.behavior.threshold, mixed.motif.clip) == ("std", "quantile", 5.0)
    # The ensemble's optimiser is DreamerV3's Plan2Explore one in both; its depth follows the size.
    assert (paper.agent.ensemble_lr, paper.agent.ensemble_eps, paper.agent.ensemble_grad_clip) == (1e-4, 1e-5, 100.0)
    assert load_config("keychest").agent.ensemble_layers == 2 and load_config("pokemon").agent.ensemble_layers == 4


def test_defaults_are_the_dreamerv3_2023_spec():
    a = Config().agent
    assert ((a.stoch, a.classes, a.unimix, a.free_nats, a.dyn_scale, a.rep_scale, a.bins)
            == (32, 32, 0.01, 1.0, 0.5, 0.1, 255))
    assert a.horizon == 15 and a.entropy == 3e-4


def test_robodesk_and_pokemon_presets_follow_the_paper_and_the_authors():
    variants = {name: load_config(name).behavior for name in
                ("robodesk-gpt4-2cam", "robodesk-gpt4-right", "robodesk-oracle-p2x", "robodesk-oracle-ceeus")}
    assert [b.quantile for b in variants.values()] == [0.75, 0.85, 0.75, 0.80]
    assert [b.alpha_explore for b in variants.values()] == [0.1, 0.1, 0.05, 0.01]
    assert all((b.beta_explore, b.alpha_go, b.beta_go, b.chi) == (1.0, 1.0, 0.0, 0.0) for b in variants.values())
    assert all(load_config(name).motif.clip == 200.0 for name in variants)  # the authors' Robodesk clip
    assert load_config("robodesk-gpt4-2cam").env.kwargs == {"action_repeat": 2}
    # Pokemon: the paper's table (0.025, 0.5, 0.5, 0.1, k 0.6) disagrees with the authors' config; ours follows them.
    pokemon = load_config("pokemon")
    assert (pokemon.behavior.chi, pokemon.behavior.alpha_explore, pokemon.behavior.beta_explore,
            pokemon.behavior.alpha_go, pokemon.behavior.beta_go, pokemon.behavior.quantile) == (
        1.0, 1.0, 0.5, 1.0, 0.5, 0.75)
    assert pokemon.agent.deter == 2048
    tiny = load_config("keychest-tiny")
    assert tiny.agent.deter == 256 and tiny.behavior.alpha_explore == 0.25


def test_annotation_distillation_and_pipeline_settings_are_config_sections():
    cfg = load_config("default", ["annotate.pairs=300", "annotate.views=[right, left]", "distill.grid_lr=[1e-4]",
                                  "pipeline.seeds=[0, 1]", "pipeline.baselines=[p2e, motif]"])
    assert cfg.annotate.pairs == 300 and cfg.annotate.views == ["right", "left"]
    assert cfg.distill.grid_lr == (1e-4,) and cfg.pipeline.seeds == [0, 1]
    from sensei.config import from_dict

    assert from_dict(yaml.safe_load(yaml.safe_dump(to_dict(cfg)))) == cfg
    with pytest.raises(ConfigError, match="annotate.pairs"):
        load_config("default", ["annotate.pairs=0"])
    with pytest.raises(ConfigError, match="pipeline.seeds"):
        load_config("default", ["pipeline.seeds=[a]"])
    with pytest.raises(ConfigError, match="did you mean 'annotate.concurrency'"):
        load_config("default", ["annotate.concurency=4"])


def test_the_demo_is_a_preset_of_the_pipeline():
    cfg = load_config("demo")
    assert (cfg.env.id, cfg.annotate.annotator, cfg.annotate.pairs) == ("minigrid:DoorKey-5x5", "oracle", 1500)
    assert (cfg.pipeline.collect_steps, cfg.pipeline.explore_steps, cfg.distill.epochs) == (3000, 4000, 8)


def test_every_key_has_help_text_from_its_field_metadata(capsys):
    from sensei.cli import main
    from sensei.config import all_keys, keys_help

    helps = {key: text for key, _, text in keys_help()}
    assert set(helps) == set(all_keys())
    assert helps["distill.weight_decay"] == "Adam's L2 weight decay"
    assert helps["annotate.api_key_env"].startswith("environment variable holding the API key")
    assert main(["config", "--keys"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "agent.train_ratio = 512.0    # replayed steps per policy step" in lines
    assert len(lines) == len(helps)


def test_config_that_did_nothing_is_gone():
    from sensei.config import all_keys

    assert not {"replay.recent_fraction", "agent.image_loss"} & set(all_keys())


def test_help_and_range_live_in_each_fields_metadata():
    import dataclasses

    from sensei.config import keys_help, ranges
    from sensei.config.schema import SECTIONS

    for name, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            assert f.metadata["help"], f"{name}.{f.name} has no help text"
    helps = {key: text for key, _, text in keys_help()}
    assert helps["behavior.quantile"] == SECTIONS["behavior"].__dataclass_fields__["quantile"].metadata["help"]
    assert ranges()["behavior.quantile"] == "(0, 1)" and ranges()["agent.bins"] == ">= 2"
    assert "behavior.chi" not in ranges()  # a field without a range


@pytest.mark.parametrize("changes, message", [
    ({"behavior.quantile": 1.5}, "behavior.quantile must lie in (0, 1), got 1.5; fix it with --set behavior.quantile="),
    ({"agent.model_lr": 0.0}, "agent.model_lr must be > 0, got 0.0"),
    ({"distill.grid_lr": [1e-4, -1.0]}, "each value of distill.grid_lr must be > 0"),
])
def test_a_range_violation_names_the_key_and_the_fix(changes, message):
    with pytest.raises(ConfigError) as err:
        load_config("default", changes)
    assert message in str(err.value)


def test_typed_changes_are_the_command_lines_texts_read_once():
    from sensei.config import parse_override

    texts = ["agent.model_lr=1e-5", "env.parallel=true", "env.max_steps=null", "env.kwargs.foo=[1, 2]",
             "run.task=1", "annotate.job=null", "distill.grid_lr=[1e-4, 3e-5]", "agent.size=tiny"]
    typed = {"agent.model_lr": 1e-5, "env.parallel": True, "env.max_steps": None, "env.kwargs.foo": [1, 2],
             "run.task": "1", "annotate.job": None, "distill.grid_lr": (1e-4, 3e-5), "agent.size": "tiny"}
    assert dict(parse_override(t) for t in texts) == {**typed, "distill.grid_lr": [1e-4, 3e-5]}
    assert load_config("debug", typed) == load_config("debug", texts)
    assert load_config("debug", {"run.task": "1"}).run.task == "1"  # a text field keeps text as written
    with pytest.raises(ConfigError, match="env.parallel: expected true or false, got 'true'"):
        load_config("debug", {"env.parallel": "true"})  # typed: the text "true" is not a bool
    with pytest.raises(ConfigError, match="did you mean 'agent.size'"):
        parse_override("agent.sise=tiny")


def test_typed_changes_round_trip_through_a_run_folder(tmp_path):
    from sensei.phases import finetune_config

    cfg = load_config(["keyroom", "debug"], {"behavior.variant": "authors", "distill.grid_lr": [1e-4],
                                             "env.kwargs.views": ["right"], "motif.clip": None})
    save_config(cfg, tmp_path / "config.yaml")
    again = read_config(tmp_path / "config.yaml")
    assert again == cfg and again.distill.grid_lr == (1e-4,) and again.env.kwargs == {"views": ["right"]}
    tuned = finetune_config(again, "reward", 100, False, {"behavior.variant": "paper", "run.progress": False})
    assert (tuned.behavior.name, tuned.behavior.variant, tuned.run.progress, tuned.run.prefill) == (
        "dreamer", "paper", False, 0)
    assert again.behavior.name == "sensei"  # load_config copies its base


def test_presets_are_data_with_includes():
    from importlib import resources

    from sensei.config.presets import read_presets

    text = resources.files("sensei.config").joinpath("presets.yaml").read_text()
    assert read_presets(text) == PRESETS
    assert load_config("keyroom-tiny") == load_config(["keyroom", "tiny"], {"run.steps": 50000})
    assert read_presets("a: {x.y: 1}\nb: {include: [a], x.y: 2, x.z: 3}")["b"] == {"x.y": 2, "x.z": 3}
    with pytest.raises(ConfigError, match="includes 'c'"):
        read_presets("a: {include: [c]}")


def test_an_old_config_file_with_its_header_and_missing_keys_loads(tmp_path):
    path = tmp_path / "config.yaml"
    path.write_text("# behavior.variant=authors: behavior.r_dis=std, behavior.switch_on=return\n"
                    "env: {id: 'minigrid:DoorKey-5x5'}\nagent: {size: debug, deter: 64}\n"
                    "behavior: {name: sensei, variant: authors, r_dis: std, switch_on: return, threshold: scale,\n"
                    "           continuation: mode}\nmotif: {normalize: false, clip: 100.0}\n")
    cfg = read_config(path)
    assert cfg.behavior.threshold is None and cfg.motif.center is None  # equal to the variant's: follows it
    assert (cfg.agent.deter, cfg.agent.units, cfg.behavior.min_spread) == (64, 64, 0.0)


def test_the_config_package_imports_neither_torch_nor_numpy_nor_the_agent():
    import subprocess
    import sys

    code = ("import sys, sensei.config, sensei.config.behaviors, sensei.config.variants; "
            "assert not {'torch', 'numpy'} & set(sys.modules), 'torch or numpy'; "
            "assert not [m for m in sys.modules if m.startswith('sensei.agent')], 'sensei.agent'")
    subprocess.run([sys.executable, "-c", code], check=True)
