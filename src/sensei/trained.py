"""A trained run's artifacts, with one owner: what its checkpoint holds, its agent, its world model, its R_psi scorer.

Where a run folder's files lie, the latest -> previous fallback and the atomic write are
:class:`sensei.rundir.RunFolder`'s (the bytes through :func:`sensei.utils.atomic_torch_save`, the one
torch writer); what goes into a checkpoint and how a trained run's parts are rebuilt from one are here::

    checkpoint_state(config, model, counters, totals, replay)  the one checkpoint format (Trainer, SB3 baselines)
    restore_rng(state)                                     the RNG states it holds, put back on resume
    agent_from(path, cfg=None, device=None)                a run's agent: eval, the policy API, the report
    world_model_into(agent, run_dir)                       another run's world model (finetune)
    FrameScorer.for_config(cfg)                            R_psi scoring frames (the loop, eval)
    reward_model_for(checkpoint, cfg)                      R_psi and its scoring options (relabel)
"""

from __future__ import annotations

import os
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch

from sensei import paths
from sensei.agent import Agent
from sensei.agent.agent import SAVE_FORMAT
from sensei.config import Config, from_dict, read_config
from sensei.config.variants import reward_options
from sensei.envs.base import make_env
from sensei.errors import SenseiError
from sensei.rundir import RunFolder
from sensei.utils import resolve_device, verified_torch_load

if TYPE_CHECKING:
    import gymnasium as gym

    from sensei.motif.model import RewardModel

#: R_psi as the loop calls it: ``score(frames (N, H, W, 3) uint8, vectors (N, D) or None) -> (N,) r_sem``.
Score = Callable[[np.ndarray, "np.ndarray | None"], np.ndarray]


# -- the checkpoint's content ------------------------------------------------------------------
def checkpoint_state(config: dict[str, Any], model: dict[str, Any], counters: dict[str, int], totals: dict[str, int],
                     replay: dict[str, Any] | None = None) -> dict[str, Any]:
    """A run's checkpoint: ``model`` (``{"agent": ...}``, or a baseline's ``{"sb3": ..., "rnd": ...}``), the
    counters and interaction totals, the replay's state (the chunks it counts; None: a run without
    replay), the torch / numpy / Python RNG states and ``config``, the run's config as ``to_dict`` wrote it (the
    truth a resume checks against)."""
    return {**model, "counters": dict(counters), "totals": dict(totals),
            **({"replay": replay} if replay is not None else {}),
            "torch_rng": torch.get_rng_state(), "numpy_rng": np.random.get_state(), "python_rng": random.getstate(),
            "config": config}


def restore_rng(state: dict[str, Any]) -> None:
    """Put back the RNG states a :func:`checkpoint_state` holds."""
    torch.set_rng_state(state["torch_rng"])
    np.random.set_state(state["numpy_rng"])
    random.setstate(state["python_rng"])


# -- a run's agent -----------------------------------------------------------------------------
@dataclass
class TrainedAgent:
    """A run's agent with the config it was built with, where it came from and the counters it was saved at."""

    agent: Agent
    cfg: Config
    run_dir: Path | None = None
    counters: dict[str, int] = field(default_factory=dict)

    def make_env(self, **kwargs: Any) -> gym.Env[Any, Any]:
        """A fresh env of the run's config (``kwargs`` override its constructor arguments); close it after use."""
        env = self.cfg.env
        made: gym.Env[Any, Any] = make_env(env.id, **{"max_steps": env.max_steps, "obs": env.obs, **env.kwargs,
                                                      **kwargs})
        return made


def agent_from(path: str | os.PathLike[str], cfg: Config | None = None, device: str | None = None) -> TrainedAgent:
    """The agent of a trained run with the weights of its checkpoint.

    ``path``: a run folder (its latest readable checkpoint, ``latest.pt`` else ``previous.pt`` with a
    warning), one of its checkpoint files, or a file written by :meth:`sensei.Agent.save`. The agent is
    built with ``cfg`` if given, else the run folder's ``config.yaml``, else the checkpoint's copy of
    the config. ``device``: where it runs (None: the config's ``agent.device``).
    """
    path = Path(path)
    if path.is_dir():
        run_dir: Path | None = path
        state = RunFolder(path).read_checkpoint()
        if state is None:
            raise SenseiError(f"{path} has no checkpoint yet ({path / paths.CHECKPOINT_FILE})",
                              fix="train it first (re-running resumes), or pass a run folder of "
                                  "`sensei train/explore/finetune`")
        checkpoint = Path(state["file"])
    elif path.is_file():
        try:
            state = verified_torch_load(path)
        except Exception as err:  # noqa: BLE001 - torch raises many kinds for a file that is not its own
            raise SenseiError(f"{path} is not a sensei checkpoint or saved agent ({type(err).__name__}: "
                              f"{str(err).splitlines()[0][:100] if str(err) else ''})") from err
        if isinstance(state, dict) and state.get("format") == SAVE_FORMAT:
            agent = Agent.load(path, device=device)
            return TrainedAgent(agent, agent.cfg)
        run_dir = path.parent.parent if path.parent.name == Path(paths.CHECKPOINT_FILE).parent.name else None
        checkpoint = path
    else:
        raise SenseiError(f"{path} does not exist; pass a run folder (with {paths.CHECKPOINT_FILE})")
    if not isinstance(state, dict) or "agent" not in state or "counters" not in state:
        raise SenseiError(f"{path} is not a sensei checkpoint (no agent state); pass a run folder of "
                          "`sensei train/explore/finetune`")
    given = cfg is not None
    yaml_file = run_dir / paths.CONFIG_FILE if run_dir is not None else None
    if cfg is None and yaml_file is not None and yaml_file.exists():
        cfg = read_config(yaml_file)
    elif cfg is None and "config" in state:
        cfg, yaml_file = from_dict(state["config"]), None
    elif cfg is None:
        raise SenseiError(f"{path} holds no config and has no {paths.CONFIG_FILE} beside it")
    if device is not None:
        cfg.agent.device = device
    env = make_env(cfg.env.id, max_steps=cfg.env.max_steps, obs=cfg.env.obs, **cfg.env.kwargs)  # for its spaces
    try:
        obs_space = cast("gym.spaces.Dict", env.observation_space)  # the contract's (sensei.envs.base)
        agent = Agent.from_state(obs_space, env.action_space, cfg, state["agent"])
    except SenseiError as err:  # the agent's own words name no file
        against = "the config passed" if given else (yaml_file or "the checkpoint's own config")
        raise SenseiError(f"{checkpoint} does not match the config it is loaded with ({against}): {err.problem}",
                          fix="put back the config.yaml the run was trained with (the checkpoint keeps a copy), "
                              "or move that checkpoint aside if it came from another run") from err
    finally:
        env.close()  # type: ignore[no-untyped-call]
    return TrainedAgent(agent, cfg, run_dir, dict(state["counters"]))


def world_model_into(agent: Agent, run_dir: str | os.PathLike[str]) -> None:
    """Initialise ``agent``'s world model from the latest checkpoint of another run (finetuning).

    Heads the new agent does not have (e.g. ``r_sem`` when finetuning a SENSEI world model
    with a task-only behaviour) are left out; every other tensor must match in shape.
    """
    folder = RunFolder(Path(run_dir))
    state = folder.read_checkpoint()
    if state is None:
        raise SenseiError(f"{run_dir} has no checkpoint to initialise from (expected {folder.latest})")
    nets = state["agent"]["nets"]
    prefix = "world_model."
    own = agent.world_model.state_dict()
    weights = {k[len(prefix):]: v for k, v in nets.items() if k.startswith(prefix) and k[len(prefix):] in own}
    mismatched = [k for k, v in weights.items() if v.shape != own[k].shape]
    if mismatched:
        raise SenseiError(f"world model of {run_dir} has other sizes ({mismatched[0]})", fix="finetune with its config")
    missing = [k for k in own if k not in weights and not k.startswith("heads.")]
    if missing:
        raise SenseiError(f"world model of {run_dir} lacks {missing[0]}", fix="finetune with its config")
    agent.world_model.load_state_dict(weights, strict=False)


# -- R_psi -------------------------------------------------------------------------------------
def reward_model_for(checkpoint: str | os.PathLike[str], cfg: Config) -> tuple[RewardModel, dict[str, Any]]:
    """R_psi of ``checkpoint`` on ``cfg``'s device, checked against ``cfg``'s env (``motif.allow_env_mismatch``),
    and the options ``RewardModel.score`` takes as the run's variant says (``normalize``, ``center``, ``clip``)."""
    from sensei.motif.model import check_env, load_reward_model  # torch + safetensors: only a run with R_psi

    model = load_reward_model(checkpoint, device=resolve_device(cfg.agent.device))
    check_env(model, cfg.env.id, cfg.motif.allow_env_mismatch)
    return model, reward_options(cfg)


class FrameScorer:
    """r_sem of env frames: R_psi (``motif.checkpoint``, or a given ``score(frames, vectors)``) on the
    annotation frame it was trained on, one batched call for all envs."""

    def __init__(self, score: Score | None, view: str = "main", reference_spread: float | None = None):
        self.score, self.view = score, view
        # R_psi's std on its training data in the units the replay stores (the switch's early phase)
        self.reference_spread = reference_spread

    @classmethod
    def for_config(cls, cfg: Config) -> FrameScorer:
        """R_psi of ``cfg.motif.checkpoint`` scoring as the run's variant says; one that scores nothing
        without a checkpoint."""
        if not cfg.motif.checkpoint:
            return cls(None)
        model, options = reward_model_for(cfg.motif.checkpoint, cfg)
        return cls(lambda frames, vector: model.score(frames, vector, **options),
                   view=model.metadata.get("train_view", "main"),
                   reference_spread=1.0 if options["normalize"] else float(model.stats.std))

    @classmethod
    def given(cls, score: Score) -> FrameScorer:
        """A scorer of the caller's ``score`` (its ``reference_spread`` attribute, if any, kept)."""
        return cls(score, reference_spread=getattr(score, "reference_spread", None))

    def __call__(self, obs_list: list[dict[str, Any]], infos: list[dict[str, Any]]) -> list[float | None]:
        """r_sem of each env's current frame (None without R_psi)."""
        if self.score is None:
            return [None] * len(infos)
        frames = np.stack([info["frames"][self.view] for info in infos])
        vector = np.stack([obs["vector"] for obs in obs_list]) if "vector" in obs_list[0] else None
        return [float(r) for r in self.score(frames, vector)]
