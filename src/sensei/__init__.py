"""sensei: semantic exploration guided by foundation models (SENSEI, ICML 2025), in PyTorch.

The public API (everything the CLI does is one of these calls)::

    import sensei

    cfg = sensei.load_config(["debug"], ["env.id=minigrid:DoorKey-5x5"])
    data = sensei.collect("runs/py/collect", cfg, steps=2000)        # D_init with Plan2Explore
    sensei.annotate(data.run_dir, annotator="oracle", pairs=500)      # preference labels (SQLite)
    reward = sensei.distill(data.run_dir, epochs=10)                  # R_psi -> runs/py/collect/motif
    run = sensei.explore("runs/py/sensei", cfg, motif=reward.out_dir)  # SENSEI
    sensei.finetune(run.run_dir, steps=2000)                          # a downstream task
    policy = sensei.load_policy(run.run_dir, which="explore")         # a trained policy, SB3-style
    action, state = policy.predict(obs, state)                        # in the env's own action units

Environments: :func:`make_env` (``family:name`` ids, see :func:`list_envs`); configuration:
:class:`Config`, :func:`load_config` (presets + ``section.key=value`` overrides); the agent:
:class:`Agent` (``act``, ``train_step``, ``save``/``load``); a run's policy: :func:`load_policy`
(:class:`Policy`, ``predict``); phases: :func:`collect`, :func:`annotate`, :func:`distill`,
:func:`explore`, :func:`train`, :func:`finetune`, :func:`reannotate`, :func:`pipeline`,
:func:`demo`, each ``phase(run_dir, cfg=None, *, keywords)`` returning one of the dataclasses of
:mod:`sensei.results` (:class:`RunResult`, :class:`AnnotateResult`, :class:`TrainResult`,
:class:`ReannotateResult`, :class:`PipelineResult`). Every phase resumes when called again on the same folder.

The names are imported on first use, so ``import sensei`` (and the ``sensei`` command's ``--help``)
does not load torch.
"""

from __future__ import annotations

from sensei.lazy import lazy_getattr

__version__ = "0.1.0"

# name -> the module that defines it; imported on first access (PEP 562).
_LAZY = {
    "Agent": "sensei.agent",
    "Config": "sensei.config", "load_config": "sensei.config", "read_config": "sensei.config",
    "save_config": "sensei.config",
    "list_envs": "sensei.envs", "make_env": "sensei.envs",
    "ConfigError": "sensei.errors", "EnvError": "sensei.errors", "SenseiError": "sensei.errors",
    "Policy": "sensei.policy", "load_policy": "sensei.policy",
    **{name: "sensei.phases" for name in ("annotate", "collect", "distill", "explore", "finetune", "train")},
    **{name: "sensei.stages" for name in ("demo", "pipeline", "reannotate")},
    **{name: "sensei.results" for name in ("AnnotateResult", "PipelineResult", "ReannotateResult", "RunResult",
                                           "TrainResult")},
}

__all__ = ["Agent", "AnnotateResult", "Config", "ConfigError", "EnvError", "PipelineResult", "Policy",
           "ReannotateResult", "RunResult", "SenseiError", "TrainResult", "annotate", "collect", "demo", "distill",
           "explore", "finetune", "list_envs", "load_config", "load_policy", "make_env", "pipeline", "read_config",
           "reannotate", "save_config", "train"]


__getattr__ = lazy_getattr(__name__, _LAZY)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
