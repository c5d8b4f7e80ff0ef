"""Typed configuration: dataclasses, model-size presets, named presets, dotted overrides.

A config is plain data. ``load_config(preset, overrides)`` builds one from a named preset
and ``section.key=value`` strings (the CLI's ``--set``), validates every value against the
field's type, fills model sizes from ``agent.size`` and returns a :class:`Config`.
``save_config`` writes the resolved config as YAML into a run folder.
"""

from __future__ import annotations

import dataclasses
import inspect
import io
import tokenize
import os
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional

import yaml

from sensei.errors import ConfigError, did_you_mean
from sensei.variants import DEFAULT_VARIANT, describe_variant, resolve_variant, unresolve_variant


@dataclass
class EnvConfig:
    """Which environment, how many copies, and what is stored per step."""

    id: str = "minigrid:DoorKey-5x5"  # family:name, e.g. minigrid:DoorKey-5x5 (`sensei envs` lists them)
    num_envs: int = 1  # env copies stepped together (run.steps counts the steps of all of them)
    parallel: bool = False  # run each env copy in its own subprocess
    seed: int = 0  # seed of the first env copy's first episode (copy i: seed + 1000 i)
    max_steps: Optional[int] = None  # episode length; None keeps the env's own default
    kwargs: dict = field(default_factory=dict)  # passed to the env family's constructor


@dataclass
class AgentConfig:
    """DreamerV3 world model, actor-critic and Plan2Explore ensemble (2023 spec)."""

    size: Literal["debug", "tiny", "S", "M", "L"] = "debug"  # model size: fills the sizes left at null (SIZES)
    # Filled from ``size`` when left at None (see SIZES).
    deter: Optional[int] = None  # GRU state size of the RSSM (null: from agent.size)
    units: Optional[int] = None  # hidden units of the MLPs (null: from agent.size)
    layers: Optional[int] = None  # hidden layers of the MLPs (null: from agent.size)
    cnn_depth: Optional[int] = None  # channels of the first conv layer, doubled per layer (null: from agent.size)
    stoch: int = 32  # categorical latents of the RSSM's stochastic state
    classes: int = 32  # classes per categorical latent
    unimix: float = 0.01  # share of uniform mixed into every categorical (DreamerV3: 1%)
    bins: int = 255  # bins of the twohot reward and value heads
    free_nats: float = 1.0  # KL below this many nats is not penalised
    dyn_scale: float = 0.5  # weight of the dynamics KL term (trains the prior)
    rep_scale: float = 0.1  # weight of the representation KL term (trains the posterior)
    model_lr: float = 1e-4  # world model learning rate (Adam)
    model_eps: float = 1e-8  # world model Adam epsilon
    model_grad_clip: float = 1000.0  # world model gradient-norm clip
    actor_lr: float = 3e-5  # actor learning rate (Adam)
    critic_lr: float = 3e-5  # critic learning rate (Adam)
    ac_eps: float = 1e-5  # actor and critic Adam epsilon
    ac_grad_clip: float = 100.0  # actor and critic gradient-norm clip
    horizon: int = 15  # imagination steps per actor-critic update
    discount: float = 0.997  # 1 - 1/333, DreamerV3
    lambda_: float = 0.95  # lambda of the lambda-returns
    entropy: float = 3e-4  # actor entropy bonus (scale of normalised returns)
    slow_critic_fraction: float = 0.02  # EMA rate of the slow (target) critic
    slow_critic_every: int = 1  # updates between slow-critic EMA steps
    retnorm_low: float = 5.0  # lower percentile of the return normaliser's range
    retnorm_high: float = 95.0  # upper percentile of the return normaliser's range
    retnorm_decay: float = 0.99  # EMA decay of the return normaliser's percentiles
    ensemble_size: int = 8  # Plan2Explore ensemble members (r_dis = their disagreement)
    ensemble_units: Optional[int] = None  # hidden units of each ensemble member (null: from agent.size)
    ensemble_layers: Optional[int] = None  # hidden layers of each member; None: the model size's (authors' code)
    ensemble_lr: float = 1e-4  # the ensemble's Adam: DreamerV3's Plan2Explore expl_opt (lr 1e-4, eps 1e-5, clip 100)
    ensemble_eps: float = 1e-5  # ensemble Adam epsilon
    ensemble_grad_clip: float = 100.0  # ensemble gradient-norm clip
    batch_size: int = 16  # sequences per training batch (B)
    batch_length: int = 64  # steps per training sequence (T)
    train_ratio: float = 512.0  # replayed steps per policy step
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    threads: Optional[int] = None  # torch intra-op threads; None keeps torch's default
    # auto: bf16 where this machine multiplies bf16 natively (measured once per machine), else fp32
    precision: Literal["auto", "fp32", "bf16"] = "fp32"  # fp32 | bf16 (autocast) | auto (bf16 only where native)
    compile: bool = False  # torch.compile the train step's fixed-shape pieces (sensei.agent.compiled)
    compile_pieces: list = field(default_factory=lambda: ["world_model", "ensemble", "imagine"])  # what agent.compile compiles
    compile_cache: Optional[str] = None  # inductor's persistent cache; None: $SENSEI_CACHE_DIR/inductor
    channels_last: bool = True  # NHWC convolutions (about 12% faster on CPU)
    actor_grad_cont: Literal["backprop", "reinforce"] = "backprop"  # actor gradient for continuous actions
    task_heads: list = field(default_factory=list)  # extra twohot heads predicting batch[name] (stop-gradient)


SIZES: dict[str, dict[str, int]] = {
    "debug": dict(deter=64, units=64, layers=1, cnn_depth=8, ensemble_units=64, ensemble_layers=1),
    "tiny": dict(deter=256, units=256, layers=2, cnn_depth=16, ensemble_units=256, ensemble_layers=2),
    "S": dict(deter=512, units=512, layers=2, cnn_depth=32, ensemble_units=512, ensemble_layers=2),
    "M": dict(deter=1024, units=640, layers=3, cnn_depth=48, ensemble_units=640, ensemble_layers=3),
    "L": dict(deter=2048, units=768, layers=4, cnn_depth=64, ensemble_units=768, ensemble_layers=4),
}

@dataclass
class BehaviorConfig:
    """What the acting policy maximises. Symbols as in the paper's eq. r_expl (full form)."""

    name: str = "p2e"  # a behaviour of sensei.agent.behaviors.BEHAVIOR_TABLE (dreamer, p2e, sensei, ...)
    chi: float = 0.0  # weight of the task reward r in the exploration reward
    beta: float = 1.0  # p2e: weight of r_dis  (r_expl = chi * r + beta * r_dis)
    alpha_explore: float = 0.3  # SENSEI explore mode: weight of r_sem
    beta_explore: float = 1.0  # SENSEI explore mode: weight of r_dis
    alpha_go: float = 1.0  # SENSEI go mode: weight of r_sem
    beta_go: float = 0.1  # SENSEI go mode: weight of r_dis
    quantile: float = 0.9  # k of Q_k
    quantile_ema: float = 0.99  # EMA decay of the switch's quantile threshold (threshold=quantile)
    task_policy: bool = False  # also train a task (dreamer) policy on the same world model
    # Where the paper's text and the authors' code differ (README "Exploration reward"): every key
    # below left at null follows `variant` (sensei.variants); each can also be set on its own.
    variant: Literal["offset_free", "authors", "paper"] = DEFAULT_VARIANT  # offset_free (default), authors, paper
    r_dis: Optional[Literal["std", "variance"]] = None  # across members; authors std, paper variance
    switch_on: Optional[Literal["reward", "return"]] = None  # s_t: authors the r_sem return, paper predicted r_sem
    # authors max(1, P_k - P_5); paper an EMA of the batch k-quantile; standardized (offset_free) the same
    # EMA taken in units of the batch's std about its mean, so a drifting head level cannot outrun it
    threshold: Optional[Literal["scale", "quantile", "standardized"]] = None
    continuation: Optional[Literal["mode", "probability"]] = None  # imagined discount: authors mode, paper prob.
    # Early phase (off by default): while the r_sem head's spread across imagined states is below this
    # fraction of R_psi's spread on its training data, SENSEI stays in "explore" (quantile thresholds only).
    min_spread: float = 0.0  # explore-only until the r_sem head's std across states >= this x R_psi's std on D_init
    normalize_weights: bool = True  # weights / sum(explore weights), in both variants


@dataclass
class ReplayConfig:
    """The on-disk replay: what is kept and how the annotation frames are sampled."""

    capacity: Optional[int] = None  # steps kept for sampling; None keeps everything
    chunk: int = 256  # steps per file written to disk
    frame_every: int = 1  # keep the high-resolution annotation frames of every k-th step


@dataclass
class MotifConfig:
    """The distilled semantic reward R_psi used during exploration."""

    checkpoint: Optional[str] = None  # folder written by `sensei distill`
    normalize: Optional[bool] = None  # standardise R_psi with its training-set stats; null: paper yes, authors no
    clip: Optional[float] = None  # clip r_sem to +-clip; null: authors 100 (MiniHack), paper no clip
    # Subtract R_psi's training-set mean before clipping: a Bradley-Terry R_psi is defined only up to
    # an additive constant, which otherwise decides how much the agent likes staying alive.
    center: Optional[bool] = None  # subtract R_psi's training-set mean; null: offset_free yes, authors/paper no
    allow_env_mismatch: bool = False  # use a reward model distilled on another env (its metadata's env)


@dataclass
class RunConfig:
    """The outer loop: length, logging, evaluation and checkpoints."""

    steps: int = 1000  # environment steps (summed over parallel envs)
    prefill: int = 256  # random steps before training starts
    log_every: int = 200  # env steps between metrics records (metrics.jsonl, TensorBoard, the progress line)
    eval_every: int = 0  # 0 disables evaluation episodes
    eval_episodes: int = 1  # episodes per evaluation (run.eval_every)
    checkpoint_every: int = 500  # env steps between checkpoints (what an interrupted run resumes from)
    seed: int = 0  # seed of torch, numpy, replay sampling and random actions
    progress: bool = True  # show a progress bar
    initial_dataset: bool = False  # marks the replay as D_init (set by `sensei collect`)
    task: str = "reward"  # the task reward: "reward" = the env's reward, else info["task_rewards"][task]
    report_every: int = 0  # env steps between open-loop world-model pictures in the logs; 0 disables
    logger: Literal["tensorboard", "wandb", "both"] = "tensorboard"  # wandb needs `pip install 'sensei[wandb]'`
    wandb_project: str = "sensei"  # Weights & Biases project (run.logger=wandb or both)


@dataclass
class DistillConfig:
    """Training R_psi (`sensei distill`); defaults from the paper's table "MOTIF Training" (MiniHack)."""

    epochs: int = 50  # passes over the training pairs; the epoch with the lowest validation loss is kept
    batch_size: int = 32  # pairs per gradient step
    lr: float = 1e-4  # Adam learning rate
    weight_decay: float = 1e-5  # Adam's L2 weight decay
    channels_max: int = 64  # the conv encoder's width (num_channels_max)
    pool: int = 4  # output size of the adaptive max-pool after the convs
    use_vector: bool = True  # use the observation 'vector' branch when the steps carry one
    val_fraction: float = 0.1  # share of the pairs held out for validation
    seed: int = 0  # split and initialisation seed
    eval_batch_size: int = 256  # pairs per forward pass when evaluating
    device: str = "cpu"  # cpu | cuda | cuda:N | auto
    # The grid searched by `sensei distill --grid` (2 x 3 x 3 x 1 = the paper's 18 combinations).
    grid_batch_size: tuple[int, ...] = (32, 64)  # batch sizes tried by --grid
    grid_lr: tuple[float, ...] = (1e-4, 3e-5, 1e-5)  # learning rates tried by --grid
    grid_weight_decay: tuple[float, ...] = (0.0, 1e-5, 1e-4)  # weight decays tried by --grid
    grid_channels_max: tuple[int, ...] = (64,)  # encoder widths tried by --grid


@dataclass
class AnnotateConfig:
    """Labelling observation pairs (`sensei annotate`): which pairs, which annotator, how fast."""

    annotator: Literal["openai", "oracle", "transformers"] = "openai"  # who answers
    job: Optional[str] = None  # label-store name under RUN/annotations/ (default: the annotator's name)
    pairs: int = 1000  # pairs in the job; asking for more extends it
    seed: int = 0  # pair sampling and presentation-order seed
    views: list = field(default_factory=lambda: ["main"])  # annotation frames; with two, kept only when both agree
    train_view: Optional[str] = None  # the frame R_psi trains on (default: the first view)
    contrastive: float = 0.0  # PRIVILEGED: share of pairs drawn across the oracle-score threshold
    contrastive_threshold: float = 0.0  # oracle score above which a step counts as interesting
    same_episode: bool = False  # allow both steps of a pair from one episode
    prompt: Optional[str] = None  # robodesk | general | minihack | pokemon | PATH.yaml | PATH.txt (default: the env's)
    concurrency: int = 16  # requests in flight
    limit: Optional[int] = None  # send at most this many requests in one invocation
    model: str = "gpt-4o"  # model id of an OpenAI-compatible endpoint
    base_url: Optional[str] = None  # e.g. http://localhost:8000/v1 for vLLM (default: OpenAI)
    api_key_env: str = "OPENAI_API_KEY"  # environment variable holding the API key (never stored)
    temperature: float = 0.2  # sampling temperature (paper: 0.2)
    detail: Literal["low", "high", "auto"] = "low"  # image detail sent to the endpoint
    image_format: Literal["png", "jpeg"] = "png"  # how frames are sent: png (lossless) or jpeg (smaller, lossy)
    jpeg_quality: int = 90  # JPEG quality 1..95 when image_format is jpeg
    max_tokens: Optional[int] = None  # reply length cap (default: from the prompt)
    timeout: float = 60.0  # seconds per request attempt
    retries: int = 6  # retries on 429 / 5xx / timeouts, with backoff
    rate_limit: Optional[float] = None  # requests per second at most
    prices: Optional[str] = None  # YAML/JSON {model: {input: USD/1M, output: USD/1M}}
    model_path: Optional[str] = None  # transformers: folder of a saved image-text-to-text model
    device: str = "auto"  # transformers: auto | cpu | cuda | cuda:N
    margin: float = 0.0  # oracle: scores this close are a tie (answer 2)
    progress: bool = True  # show a progress bar


@dataclass
class PipelineConfig:
    """`sensei pipeline`: the length of each stage and the methods compared."""

    collect_steps: int = 5000  # env steps of the initial Plan2Explore dataset D_init
    explore_steps: int = 5000  # env steps of each exploration run
    finetune_steps: int = 2000  # env steps of each downstream run; 0 skips finetuning
    baselines: list = field(default_factory=lambda: ["p2e"])  # behaviours explored beside sensei
    seeds: list = field(default_factory=lambda: [0])  # seeds of the exploration and finetuning runs
    task: str = "reward"  # downstream task: "reward" (the env's) or a name in info["task_rewards"]


@dataclass
class BaselineConfig:
    """Model-free baselines from Stable-Baselines3 (``behavior.name`` = ppo | rnd; see sensei.baselines).

    PPO defaults are SB3's Atari settings; RND follows Burda et al. 2018 (target and predictor
    nets, observations whitened and clipped, r_int divided by a running std of discounted
    intrinsic returns). The PPO reward of ``rnd`` is ``rnd_ext_coef * r + rnd_int_coef * r_int``;
    the SENSEI paper's RND baseline (Suppl., baselines) uses the intrinsic reward only.
    """

    n_steps: int = 128  # rollout length per env copy between PPO updates
    batch_size: int = 256  # PPO (and RND predictor) minibatch
    n_epochs: int = 4  # PPO passes over each rollout
    learning_rate: float = 2.5e-4  # PPO learning rate (Adam)
    gamma: float = 0.99  # PPO discount
    gae_lambda: float = 0.95  # lambda of PPO's generalised advantage estimate
    clip_range: float = 0.1  # PPO's policy-ratio clip
    ent_coef: float = 0.01  # PPO entropy bonus
    vf_coef: float = 0.5  # PPO value-loss weight
    max_grad_norm: float = 0.5  # PPO gradient-norm clip
    cnn_features: int = 256  # output width of the policy's NatureCNN on the 64x64 image
    use_vector: bool = True  # also feed obs["vector"] (when the env has one) to the policy
    rnd_ext_coef: float = 0.0  # weight of the task reward r (RND paper: 2.0)
    rnd_int_coef: float = 1.0  # weight of the normalised intrinsic reward r_int
    rnd_gamma: float = 0.99  # discount of the intrinsic returns whose running std normalises r_int
    rnd_episodic: bool = False  # PPO sees episode ends (RND paper: the intrinsic return runs on across them)
    rnd_lr: float = 1e-4  # RND predictor learning rate (Adam)
    rnd_features: int = 512  # output width of the target and predictor nets
    rnd_update_proportion: float = 1.0  # share of each rollout's steps the predictor trains on
    rnd_obs_clip: float = 5.0  # whitened observations are clipped to +-this


@dataclass
class Config:
    """The whole resolved configuration of a run."""

    env: EnvConfig = field(default_factory=EnvConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    behavior: BehaviorConfig = field(default_factory=BehaviorConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    motif: MotifConfig = field(default_factory=MotifConfig)
    run: RunConfig = field(default_factory=RunConfig)
    annotate: AnnotateConfig = field(default_factory=AnnotateConfig)
    distill: DistillConfig = field(default_factory=DistillConfig)
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)


#: The sections a training run (collect / train / explore / finetune, and the model-free baselines)
#: is made of; the others configure the annotation, distillation and pipeline phases.
TRAINING_SECTIONS = ("env", "agent", "behavior", "replay", "motif", "run", "baseline")


# Named presets: dotted overrides applied on top of the defaults. Paper values from the
# hyperparameter table (KeyRoom / KeyChest); CPU presets shrink the model and the run.
PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "debug": {
        "agent.size": "debug",
        "agent.batch_size": 4,
        "agent.batch_length": 16,
        "agent.train_ratio": 32,
        "agent.ensemble_size": 4,
        "agent.horizon": 8,
        "run.prefill": 64,
        "run.checkpoint_every": 200,
        "run.log_every": 100,
    },
    "tiny": {
        "agent.size": "tiny",
        "agent.batch_size": 16,
        "agent.batch_length": 64,
        "agent.train_ratio": 64,
    },
    # The paper's runs. Weights as source / go-explore pairs; "paper" is its hyperparameter table,
    # "authors" their public configs (as read in the review of issue 10). Where they disagree the
    # preset follows the authors (the published numbers came from their code) and says so.
    "keyroom": {  # paper table and authors agree on every value set here
        "env.id": "minihack:KeyRoom-S15",
        "env.max_steps": 600,
        "agent.size": "S",
        "agent.train_ratio": 512,
        "behavior.name": "sensei",
        "behavior.quantile": 0.90,
        "behavior.chi": 0.0,
        "behavior.alpha_explore": 0.3,
        "behavior.beta_explore": 1.0,
        "behavior.alpha_go": 1.0,
        "behavior.beta_go": 0.1,
        "motif.clip": 100.0,  # authors' MiniHack wrapper (a standardised r_sem, variant=paper, never reaches it)
        "run.steps": 500_000,
    },
    "keychest": {  # paper table and authors agree on every value set here
        "env.id": "minihack:KeyChest",
        "env.max_steps": 800,
        "agent.size": "S",
        "agent.train_ratio": 512,
        "behavior.name": "sensei",
        "behavior.quantile": 0.90,
        "behavior.chi": 0.0,
        "behavior.alpha_explore": 0.25,
        "behavior.beta_explore": 1.0,
        "behavior.alpha_go": 1.0,
        "behavior.beta_go": 0.05,
        "motif.clip": 100.0,  # authors' MiniHack wrapper
        "run.steps": 500_000,
    },
}

# CPU-sized versions of the MiniHack presets and a MiniGrid one with the same SENSEI weights.
PRESETS["keyroom-tiny"] = {**PRESETS["keyroom"], **PRESETS["tiny"], "run.steps": 50_000}
PRESETS["keychest-tiny"] = {**PRESETS["keychest"], **PRESETS["tiny"], "run.steps": 50_000}
PRESETS["minigrid-tiny"] = {**PRESETS["keychest"], **PRESETS["tiny"], "env.id": "minigrid:DoorKey-5x5",
                            "env.max_steps": 100, "run.steps": 20_000}

# Experiment-sized (issue 11, measured on the 2-core CPU; benchmarks/README.md "Experiment presets"):
# the `tiny` model with a B8 x T32 batch at train ratio 12, bf16 where the CPU multiplies it natively (AMX;
# `auto` measures, else fp32), sized so that a 20K-step
# exploration run on minigrid:DoorKey-8x8 fits in 15 minutes on 2 cores (measured: 11.6). An exploration
# preset: DreamerV3 does NOT learn the learning check (minigrid:Empty-5x5) in 16K steps at this config;
# downstream tasks on a CPU need the learning check's batch and ratio. Combine with an env preset or --env.
PRESETS["cpu"] = {
    **PRESETS["tiny"], "agent.batch_size": 8, "agent.batch_length": 32, "agent.train_ratio": 12,
    "agent.precision": "auto", "run.prefill": 1000, "run.log_every": 1000, "run.checkpoint_every": 2000,
}

# Its counterpart for learning a task on a CPU: the benchmarks' learning-check config (tiny, B16 x T32,
# train ratio 128, bf16 where the CPU has it), measured to solve minigrid:Empty-5x5 from scratch by 6.3K steps (~35 min, 2 cores).
PRESETS["cpu-task"] = {
    **PRESETS["tiny"], "agent.batch_length": 32, "agent.train_ratio": 128, "agent.precision": "auto",
    "run.prefill": 500,
}

# The paper's heavy envs (hyperparameter table). Robodesk's four variants, left to right: GPT-4
# annotations of Plan2Explore data with two cameras, GPT-4 with the right camera only, the oracle
# on Plan2Explore data, the oracle on CEE-US data; size M, 1M steps, 250 agent steps at action
# repeat 2 (the env's defaults). Only the two-camera variant renders the left camera.
# The authors' config for the two-camera run agrees with the table (M, explore r_dis 1.0 / r_sem 0.1,
# go 0 / 1.0, k 0.75, action repeat 2) and adds R_psi clipped to +-200.
for _name, (_quantile, _alpha_explore) in {
    "robodesk-gpt4-2cam": (0.75, 0.1), "robodesk-gpt4-right": (0.85, 0.1),
    "robodesk-oracle-p2x": (0.75, 0.05), "robodesk-oracle-ceeus": (0.80, 0.01),
}.items():
    PRESETS[_name] = {
        "env.id": "robodesk:desk", "env.max_steps": 250, "env.kwargs.action_repeat": 2,
        "agent.size": "M", "agent.train_ratio": 512,
        "behavior.name": "sensei", "behavior.quantile": _quantile, "behavior.chi": 0.0,
        "behavior.alpha_explore": _alpha_explore, "behavior.beta_explore": 1.0,
        "behavior.alpha_go": 1.0, "behavior.beta_go": 0.0, "motif.clip": 200.0, "run.steps": 1_000_000,
    }
    if _name != "robodesk-gpt4-2cam":
        PRESETS[_name]["env.kwargs.views"] = ["right"]
# Pokemon Red: task-based exploration (chi = 1), size L, 750K steps; episode lengths follow the
# env's 1k/2k/4k/8k schedule, so no env.max_steps. The ROM comes from SENSEI_POKEMON_ROM or
# env.kwargs.rom. Paper and authors disagree: the paper's table gives
# k 0.6, explore r_dis 0.5 / r_sem 0.025, go r_dis 0.1 / r_sem 0.5; the authors' config has k 0.75,
# explore r_dis 0.5 / r_sem 1.0 / task 1.0 and go 0.5 / 1.0 / 1.0 (the same weights in both states,
# so the switch changes nothing there). The preset follows the authors.
PRESETS["pokemon"] = {
    "env.id": "pokemon:red", "agent.size": "L", "agent.train_ratio": 512, "behavior.name": "sensei",
    "behavior.quantile": 0.75, "behavior.chi": 1.0, "behavior.alpha_explore": 1.0,
    "behavior.beta_explore": 0.5, "behavior.alpha_go": 1.0, "behavior.beta_go": 0.5,
    "behavior.beta": 0.5,  # the Plan2Explore baseline there: r + 0.5 r_dis (paper and authors)
    "run.steps": 750_000,
}

# `sensei demo`: SENSEI vs Plan2Explore on a small MiniGrid task with the oracle annotator, sized
# for a 2-core CPU (about 12 minutes; see README). `sensei demo` = `sensei pipeline --preset demo`.
PRESETS["demo"] = {
    **PRESETS["tiny"], "env.id": "minigrid:DoorKey-5x5", "env.max_steps": 100,
    "agent.batch_size": 8, "agent.batch_length": 32, "agent.train_ratio": 16, "agent.threads": 2,
    "run.prefill": 500, "run.log_every": 500, "run.checkpoint_every": 1000, "replay.frame_every": 1,
    "annotate.annotator": "oracle", "annotate.pairs": 1500, "distill.epochs": 8,
    "pipeline.collect_steps": 3000, "pipeline.explore_steps": 4000, "pipeline.finetune_steps": 1500,
    "pipeline.baselines": ["p2e"], "pipeline.seeds": [0],
}


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def coerce(value: Any, tp: Any, key: str) -> Any:
    """Check ``value`` against the dataclass field type ``tp``; convert strings from the CLI."""
    inner, optional = _unwrap_optional(tp)
    if optional and isinstance(value, str) and value.strip() in ("null", "None", "~"):
        value = None
    if isinstance(value, str) and inner is not str:
        parsed = yaml.safe_load(value) if value.strip() else value
        value = parsed
    if isinstance(value, str) and inner in (int, float):
        try:
            value = float(value)
        except ValueError:
            pass
    if value is None:
        if optional:
            return None
        raise ConfigError(f"{key}: a value is required (got null)")
    origin = typing.get_origin(inner)
    if origin is Literal:
        choices = typing.get_args(inner)
        if value not in choices:
            raise ConfigError(f"{key}: {value!r} is not one of {', '.join(map(str, choices))}"
                              f"{did_you_mean(value, choices)}")
        return value
    if inner is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: expected true or false, got {value!r}")
    if inner is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return int(value)
    if inner is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if inner is str:
        return str(value)
    if origin is tuple:
        items = yaml.safe_load(value) if isinstance(value, str) else value
        if not isinstance(items, (list, tuple)) or not items:
            raise ConfigError(f"{key}: expected a non-empty list like [1e-4, 1e-5], got {value!r}")
        element = typing.get_args(inner)[0]
        return tuple(coerce(v, element, key) for v in items)
    if inner is list or origin is list:
        if not isinstance(value, list):
            raise ConfigError(f"{key}: expected a list like [a, b], got {value!r}")
        return value
    if inner is dict or origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a mapping like {{a: 1}}, got {value!r}")
        return value
    return value


def all_keys(cfg: Config | None = None) -> list[str]:
    """Every valid dotted key, e.g. ``agent.deter``."""
    cfg = cfg or Config()
    return [
        f"{section.name}.{f.name}"
        for section in dataclasses.fields(cfg)
        for f in dataclasses.fields(getattr(cfg, section.name))
    ]


def set_key(cfg: Config, key: str, value: Any) -> None:
    """Set one dotted key in place, validating it; ``env.kwargs.foo=1`` sets a kwarg."""
    parts = key.split(".")
    if len(parts) >= 3 and parts[0] == "env" and parts[1] == "kwargs":
        cfg.env.kwargs[".".join(parts[2:])] = yaml.safe_load(value) if isinstance(value, str) else value
        return
    if len(parts) != 2 or not hasattr(cfg, parts[0]) or parts[1] not in {
        f.name for f in dataclasses.fields(getattr(cfg, parts[0]))
    }:
        hint = did_you_mean(key, all_keys(cfg), cutoff=0.5) or "; `sensei config --keys` lists them"
        raise ConfigError(f"unknown config key {key!r}{hint}")
    section = getattr(cfg, parts[0])
    ftype = typing.get_type_hints(type(section))[parts[1]]
    value = coerce(value, ftype, key)
    derived = _derived(cfg)
    if key == "agent.size" and value != cfg.agent.size:
        for name in list(derived):  # the sizes filled from the old agent.size follow the new one
            setattr(cfg.agent, name.split(".", 1)[1], None)
            derived.discard(name)
    derived.discard(key)  # set explicitly: no longer filled from agent.size
    setattr(section, parts[1], value)


def _derived(cfg: Config) -> set[str]:
    """The keys :func:`resolve_sizes` filled in (not set by anyone): a change of agent.size refills them."""
    return cfg.__dict__.setdefault("_derived_sizes", set())


def parse_override(text: str) -> tuple[str, str]:
    """Split ``key=value``; a missing ``=`` is a clear error."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like section.key=value, e.g. agent.size=tiny")
    key, value = text.split("=", 1)
    return key.strip(), value


def resolve_sizes(cfg: Config) -> Config:
    """Fill the model dimensions left at None from ``agent.size``."""
    preset = SIZES[cfg.agent.size]
    derived = _derived(cfg)
    for name, value in preset.items():
        if getattr(cfg.agent, name) is None:
            setattr(cfg.agent, name, value)
            derived.add(f"agent.{name}")
    return cfg


# The range of every numeric field (a tuple field: of each element), checked by validate(); None
# (an Optional field left unset) is always allowed. "(a, b]" style: open or closed ends.
_POSITIVE, _COUNT, _NONNEG = "> 0", ">= 1", ">= 0"
RANGES: dict[str, str] = {
    "env.num_envs": _COUNT, "env.max_steps": _COUNT,
    **{f"agent.{k}": _COUNT for k in ("deter", "units", "layers", "cnn_depth", "stoch", "classes", "horizon",
                                       "slow_critic_every", "ensemble_units", "ensemble_layers", "batch_size",
                                       "threads")},
    "agent.bins": ">= 2", "agent.batch_length": ">= 2", "agent.ensemble_size": ">= 2",
    **{f"agent.{k}": _POSITIVE for k in ("model_lr", "model_eps", "model_grad_clip", "actor_lr", "critic_lr",
                                          "ac_eps", "ac_grad_clip", "ensemble_lr", "ensemble_eps",
                                          "ensemble_grad_clip", "train_ratio")},
    **{f"agent.{k}": _NONNEG for k in ("free_nats", "dyn_scale", "rep_scale", "entropy")},
    "agent.unimix": "[0, 1)", "agent.discount": "(0, 1]", "agent.lambda_": "[0, 1]",
    "agent.slow_critic_fraction": "(0, 1]", "agent.retnorm_decay": "[0, 1)",
    "agent.retnorm_low": "[0, 100]", "agent.retnorm_high": "[0, 100]",
    "behavior.quantile": "(0, 1)", "behavior.quantile_ema": "[0, 1)", "behavior.min_spread": _NONNEG,
    "motif.clip": _POSITIVE,
    "replay.capacity": _COUNT, "replay.chunk": _COUNT, "replay.frame_every": _COUNT,
    "run.steps": _NONNEG, "run.prefill": _NONNEG, "run.log_every": _COUNT, "run.eval_every": _NONNEG,
    "run.eval_episodes": _COUNT, "run.checkpoint_every": _COUNT,
    **{f"distill.{k}": _COUNT for k in ("epochs", "batch_size", "channels_max", "pool", "eval_batch_size",
                                         "grid_batch_size", "grid_channels_max")},
    "distill.lr": _POSITIVE, "distill.grid_lr": _POSITIVE, "distill.weight_decay": _NONNEG,
    "distill.grid_weight_decay": _NONNEG, "distill.val_fraction": "(0, 1)",
    "annotate.pairs": _COUNT, "annotate.concurrency": _COUNT, "annotate.limit": _NONNEG,
    "annotate.contrastive": "[0, 1]", "annotate.temperature": _NONNEG, "annotate.max_tokens": _COUNT,
    "annotate.timeout": _POSITIVE, "annotate.retries": _NONNEG, "annotate.rate_limit": _POSITIVE,
    "annotate.margin": _NONNEG,
    "pipeline.collect_steps": _COUNT, "pipeline.explore_steps": _COUNT, "pipeline.finetune_steps": _NONNEG,
}


def _in_range(value: float, spec: str) -> bool:
    if spec.startswith(">="):
        return value >= float(spec[2:])
    if spec.startswith(">"):
        return value > float(spec[1:])
    low, high = (float(x) for x in spec[1:-1].split(","))
    return ((low <= value) if spec[0] == "[" else (low < value)) and ((value <= high) if spec[-1] == "]"
                                                                       else (value < high))


def _check_ranges(cfg: Config) -> None:
    values = flat_dict(cfg)
    for key, spec in RANGES.items():
        value = values[key]
        for item in (value if isinstance(value, (list, tuple)) else [value]):
            if item is not None and not _in_range(item, spec):
                what = "each value of " + key if isinstance(value, (list, tuple)) else key
                rule = f"be {spec}" if spec.startswith(">") else f"lie in {spec}"
                raise ConfigError(f"{what} must {rule}, got {item!r}; fix it with --set {key}=...")


def validate(cfg: Config) -> Config:
    """Every value's range (:data:`RANGES`), every name (behaviours, baselines) and the cross-field checks,
    so that a bad setting fails before any work."""
    from sensei.agent.behaviors import BEHAVIORS, behavior_spec  # the behaviour table lives with the agent

    a = cfg.agent
    behavior_spec(cfg.behavior.name)
    _check_ranges(cfg)
    if a.retnorm_low >= a.retnorm_high:
        raise ConfigError(f"agent.retnorm_low ({a.retnorm_low}) must be below agent.retnorm_high ({a.retnorm_high})")
    n = cfg.annotate
    if not n.views or not all(isinstance(v, str) and v for v in n.views):
        raise ConfigError("annotate.views needs at least one frame name, e.g. [main]")
    p = cfg.pipeline
    for name in p.baselines:
        if name not in BEHAVIORS:
            raise ConfigError(f"pipeline.baselines: unknown behaviour {name!r} (known: {', '.join(BEHAVIORS)})"
                              f"{did_you_mean(name, BEHAVIORS)}")
    if not p.seeds or not all(isinstance(x, int) and not isinstance(x, bool) for x in p.seeds):
        raise ConfigError(f"pipeline.seeds must be a list of integers like [0, 1], got {p.seeds!r}")
    return cfg


def load_config(preset: str | list[str] = "default", overrides: list[str] | None = None,
                base: Config | None = None) -> Config:
    """Build a config from preset name(s) (applied left to right) and ``key=value`` overrides."""
    cfg = base if base is not None else Config()
    names = [preset] if isinstance(preset, str) else list(preset)
    for name in names:
        if name not in PRESETS:
            raise ConfigError(f"unknown preset {name!r} (known: {', '.join(PRESETS)}){did_you_mean(name, PRESETS)}")
        for key, value in PRESETS[name].items():
            set_key(cfg, key, value)
    for text in overrides or []:
        set_key(cfg, *parse_override(text))
    return validate(resolve_sizes(cfg))


def to_dict(cfg: Config) -> dict:
    """The config as nested plain data (tuples as lists, so it is plain YAML)."""
    return {section: {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}
            for section, values in dataclasses.asdict(cfg).items()}


def from_dict(data: dict) -> Config:
    """Rebuild a config from :func:`to_dict` output, validating every key."""
    cfg = Config()
    for section, values in (data or {}).items():
        if section not in {f.name for f in dataclasses.fields(cfg)}:
            raise ConfigError(f"unknown config section {section!r}")
        for key, value in (values or {}).items():
            set_key(cfg, f"{section}.{key}", value)
    for name, value in SIZES[cfg.agent.size].items():  # sizes equal to agent.size's follow it
        if getattr(cfg.agent, name) == value:
            _derived(cfg).add(f"agent.{name}")
    # Configs written before variant keys were stored as null hold every key filled in: a value
    # equal to its variant's follows the variant (sensei.variants.unresolve_variant).
    return validate(resolve_sizes(unresolve_variant(cfg)))


def flat_dict(cfg: Config) -> dict[str, Any]:
    """``{"section.key": value}`` of every field (``env.kwargs`` stays one mapping)."""
    return {f"{section}.{key}": value for section, values in to_dict(cfg).items() for key, value in values.items()}


def changed_keys(old: Config, new: Config, sections=None, allowed=()) -> list[str]:
    """The dotted keys whose values differ between ``old`` and ``new`` (within ``sections``,
    leaving out ``allowed``), sorted; a changed ``agent.size`` stands for the sizes it fills in."""
    before, after = flat_dict(resolve_variant(old)), flat_dict(resolve_variant(new))  # as the runs use them
    keys = sorted(k for k in after if after[k] != before.get(k) and k not in allowed
                  and (sections is None or k.split(".", 1)[0] in sections))
    if "agent.size" in keys:
        follow = {f"agent.{k}" for k, v in SIZES[new.agent.size].items()
                  if after[f"agent.{k}"] == v and before.get(f"agent.{k}") == SIZES[old.agent.size][k]}
        keys = ["agent.size"] + [k for k in keys if k not in follow and k != "agent.size"]
    return keys


def describe_changes(old: Config, new: Config, keys: list[str], limit: int = 4) -> str:
    """``"a.b: 1 -> 2, ..."`` for the first ``limit`` of ``keys``."""
    before, after = flat_dict(resolve_variant(old)), flat_dict(resolve_variant(new))
    more = f" and {len(keys) - limit} more" if len(keys) > limit else ""
    return ", ".join(f"{k}: {before.get(k)!r} -> {after[k]!r}" for k in keys[:limit]) + more


def field_help(section_cls: type) -> dict[str, str]:
    """The trailing ``# comment`` of each field of a config dataclass: its help text."""
    out: dict[str, str] = {}
    tokens = tokenize.generate_tokens(io.StringIO(inspect.getsource(section_cls)).readline)
    pending: str | None = None
    line_of_field: int | None = None
    for tok in tokens:
        if tok.type == tokenize.NAME and pending is None and tok.start[1] == 4 and tok.string not in ("def", "class"):
            pending, line_of_field = tok.string, tok.start[0]
        elif tok.type == tokenize.COMMENT and pending is not None and tok.start[0] == line_of_field:
            out[pending] = tok.string.lstrip("#").strip()
        elif tok.type == tokenize.NEWLINE:
            pending = None
    return out


def keys_help(cfg: Config | None = None) -> list[tuple[str, Any, str]]:
    """``(dotted key, default, help)`` for every key, the help from the field comments."""
    cfg = cfg or Config()
    rows = []
    for section in dataclasses.fields(cfg):
        values = getattr(cfg, section.name)
        helps = field_help(type(values))
        for f in dataclasses.fields(values):
            rows.append((f"{section.name}.{f.name}", getattr(values, f.name), helps.get(f.name, "")))
    return rows


def save_config(cfg: Config, path: str | os.PathLike, notes: list[str] | tuple[str, ...] = ()) -> None:
    """Write the config as YAML, atomically, headed by comments saying what its null variant keys
    resolve to (and any ``notes``, e.g. the precision chosen); variant keys stay null so that the
    stored ``behavior.variant`` keeps deciding them when the file is loaded and changed."""
    from sensei.utils import atomic_write_text

    header = [f"# {describe_variant(cfg)}", *(f"# {line}" for line in notes)]
    text = "\n".join(header) + "\n" + yaml.safe_dump(to_dict(cfg), sort_keys=False)
    atomic_write_text(Path(path), text)


def read_config(path: str | os.PathLike) -> Config:
    """Read a config YAML written by :func:`save_config`; a ConfigError naming the file when it is
    missing, empty, garbled or holds bad values."""
    path = Path(path)
    fix = (f"restore it with `sensei doctor {path.parent} --fix` (from the run's checkpoint), "
           "or delete it to start the run afresh")
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path} does not exist; is {path.parent} a run folder?") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path} cannot be read ({err}); {fix}") from err
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"{path} is not valid YAML ({str(err).splitlines()[0]}); {fix}") from err
    if not isinstance(data, dict) or not data:
        raise ConfigError(f"{path} is {'empty' if not data else 'not a config mapping'}; {fix}")
    try:
        return from_dict(data)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}; {fix}") from err


def add_config_arguments(parser, env: bool = True, steps: bool = True, seed: bool = True) -> None:
    """Add ``--preset``/``--set`` (and the common shortcuts) to an argparse parser."""
    parser.add_argument("--preset", action="append", default=None, metavar="NAME",
                        help=f"named preset(s), applied in order (known: {', '.join(PRESETS)})")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. --set agent.size=tiny (repeatable; "
                             "`sensei config --keys` lists every key)")
    if env:
        parser.add_argument("--env", help="environment id, e.g. minigrid:DoorKey-5x5 (= env.id)")
    if steps:
        parser.add_argument("--steps", type=int, help="environment steps (= run.steps)")
    if seed:
        parser.add_argument("--seed", type=int, help="seed (= run.seed and env.seed)")


def _cli_value(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_cli_value(v) for v in value) + "]"
    return str(value)


def config_from_args(args, extra: dict[str, Any] | None = None, flags: dict[str, str] | None = None,
                     defaults: dict[str, Any] | None = None) -> Config:
    """Resolve the config named by :func:`add_config_arguments`' flags.

    Applied in order: ``defaults`` (the command's own defaults), the presets, ``flags`` (argparse
    dest -> dotted key, for the flags the user gave, i.e. not None), ``extra``, then ``--set``.
    """
    # The command's defaults go under the presets unresolved: a preset's agent.size must still fill the sizes.
    base = None
    if defaults:
        base = Config()
        for key, value in defaults.items():
            set_key(base, key, value)
    overrides = []
    for dest, key in (flags or {}).items():
        value = getattr(args, dest, None)
        if value is not None:
            overrides.append(f"{key}={_cli_value(value)}")
    overrides += [f"{k}={_cli_value(v)}" for k, v in (extra or {}).items()]
    if getattr(args, "env", None):
        overrides.append(f"env.id={args.env}")
    if getattr(args, "steps", None) is not None:
        overrides.append(f"run.steps={args.steps}")
    if getattr(args, "seed", None) is not None:
        overrides += [f"run.seed={args.seed}", f"env.seed={args.seed}"]
    return load_config(getattr(args, "preset", None) or ["default"], overrides + list(getattr(args, "overrides", [])),
                       base=base)
