"""sensei: semantic exploration guided by foundation models (SENSEI, ICML 2025), in PyTorch.

The public API (everything the CLI does is one of these calls)::

    import sensei

    cfg = sensei.load_config(["debug"], ["env.id=minigrid:DoorKey-5x5"])
    data = sensei.collect(cfg, "runs/py/collect", steps=2000)        # D_init with Plan2Explore
    sensei.annotate(data.run_dir, annotator="oracle", pairs=500)      # preference labels (SQLite)
    reward = sensei.distill(data.run_dir, epochs=10)                  # R_psi -> runs/py/collect/motif
    run = sensei.explore(cfg, "runs/py/sensei", motif=reward.out_dir)  # SENSEI
    sensei.finetune(run.run_dir, steps=2000)                          # a downstream task

Environments: :func:`make_env` (``family:name`` ids, see :func:`list_envs`); configuration:
:class:`Config`, :func:`load_config` (presets + ``section.key=value`` overrides); the agent:
:class:`Agent` (``act``, ``train_step``, ``save``/``load``); phases: :func:`collect`,
:func:`annotate`, :func:`distill`, :func:`explore`, :func:`train`, :func:`finetune`,
:func:`reannotate`, :func:`pipeline`, :func:`demo`. Every phase resumes when called again on the
same folder.
"""

__version__ = "0.1.0"

from sensei.agent import Agent
from sensei.config import Config, load_config, read_config, save_config
from sensei.envs import list_envs, make_env
from sensei.errors import ConfigError, EnvError, SenseiError
from sensei.phases import (AnnotateResult, ReannotateResult, RunResult, collect, demo, distill, explore, finetune,
                           reannotate, train)

# `sensei.annotate(...)` and `sensei.pipeline(...)` are phases too: the subpackage and the module of
# those names are callable as sensei.phases.annotate / sensei.phases.pipeline (see their docstrings).
from sensei import annotate, pipeline  # noqa: E402




__all__ = ["Agent", "AnnotateResult", "Config", "ConfigError", "EnvError", "ReannotateResult", "RunResult",
           "SenseiError", "annotate", "collect", "demo", "distill", "explore", "finetune", "list_envs",
           "load_config", "make_env", "pipeline", "read_config", "reannotate", "save_config", "train"]
