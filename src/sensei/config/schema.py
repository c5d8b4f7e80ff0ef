"""The schema: one dataclass per config section, each field with its help text and allowed range.

A field is declared with :func:`setting`, which keeps the help text (what ``sensei config --keys``
and every command's ``--help`` print) and the range that :func:`sensei.config.validate.validate`
checks in the field's ``metadata``, next to the default they describe.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

#: The default for new runs: the authors' code everywhere except the switch, which is the
#: paper's offset-free quantile rule (an EMA of the batch k-quantile), so the share of imagined
#: steps in "explore" is about 1-k whatever R_psi's arbitrary additive constant. The signal is the
#: predicted r_sem of the next state (the paper's s_t); README "Exploration reward" says why.
#: The variants themselves: :data:`sensei.config.variants.VARIANTS`.
DEFAULT_VARIANT = "offset_free"

#: Ranges, "(a, b]" style (open or closed ends) or a bound; a tuple field's range holds for each element,
#: and None (an optional field left unset) is always allowed.
POSITIVE, COUNT, NONNEG = "> 0", ">= 1", ">= 0"


def setting(default: Any = dataclasses.MISSING, doc: str = "", *, factory: Callable[[], Any] | None = None,
            bounds: str | None = None) -> Any:
    """A dataclass field whose ``metadata`` holds its help text (``"help"``) and its range (``"range"``)."""
    metadata = {"help": doc, "range": bounds}
    if factory is not None:
        return field(default_factory=factory, metadata=metadata)
    return field(default=default, metadata=metadata)


@dataclass
class EnvConfig:
    """Which environment, how many copies, and what is stored per step."""

    id: str = setting("minigrid:DoorKey-5x5", "family:name, e.g. minigrid:DoorKey-5x5 (`sensei envs` lists them)")
    num_envs: int = setting(1, "env copies stepped together (run.steps counts the steps of all of them)",
                            bounds=COUNT)
    parallel: bool = setting(False, "run each env copy in its own subprocess")
    seed: int = setting(0, "seed of the first env copy's first episode (copy i: seed + 1000 i)")
    max_steps: int | None = setting(None, "episode length; None keeps the env's own default", bounds=COUNT)
    obs: Literal["pixels", "symbolic"] = setting(
        "pixels", "what the world model sees: pixels (the 64x64 image, the paper) or symbolic (the egocentric "
        "crop's cells as ids, one-hot in, categorical out; MiniGrid and MiniHack); frames are rendered either way")
    kwargs: dict[str, Any] = setting(factory=dict, doc="passed to the env family's constructor")


@dataclass
class AgentConfig:
    """DreamerV3 world model, actor-critic and Plan2Explore ensemble (2023 spec)."""

    size: Literal["debug", "tiny", "S", "M", "L"] = setting(
        "debug", "model size: fills the sizes left at null (SIZES)")
    # Filled from ``size`` when left at None (see SIZES).
    deter: int | None = setting(None, "GRU state size of the RSSM (null: from agent.size)", bounds=COUNT)
    units: int | None = setting(None, "hidden units of the MLPs (null: from agent.size)", bounds=COUNT)
    layers: int | None = setting(None, "hidden layers of the MLPs (null: from agent.size)", bounds=COUNT)
    cnn_depth: int | None = setting(
        None, "channels of the first conv layer, doubled per layer (null: from agent.size)", bounds=COUNT)
    stoch: int = setting(32, "categorical latents of the RSSM's stochastic state", bounds=COUNT)
    classes: int = setting(32, "classes per categorical latent", bounds=COUNT)
    cell_net: Literal["mlp", "conv"] = setting(
        "mlp", "symbolic observations: mlp = each cell one-hot into an MLP, a categorical per cell out (DreamerV3's "
        "discrete inputs); conv = the crop as one-hot channels through 3x3 convolutions of agent.cnn_depth "
        "channels, in and out (filters shared by every cell)")
    unimix: float = setting(0.01, "share of uniform mixed into every categorical (DreamerV3: 1%)", bounds="[0, 1)")
    bins: int = setting(255, "bins of the twohot reward and value heads", bounds=">= 2")
    free_nats: float = setting(1.0, "KL below this many nats is not penalised", bounds=NONNEG)
    dyn_scale: float = setting(0.5, "weight of the dynamics KL term (trains the prior)", bounds=NONNEG)
    rep_scale: float = setting(0.1, "weight of the representation KL term (trains the posterior)", bounds=NONNEG)
    model_lr: float = setting(1e-4, "world model learning rate (Adam)", bounds=POSITIVE)
    model_eps: float = setting(1e-8, "world model Adam epsilon", bounds=POSITIVE)
    model_grad_clip: float = setting(1000.0, "world model gradient-norm clip", bounds=POSITIVE)
    actor_lr: float = setting(3e-5, "actor learning rate (Adam)", bounds=POSITIVE)
    critic_lr: float = setting(3e-5, "critic learning rate (Adam)", bounds=POSITIVE)
    ac_eps: float = setting(1e-5, "actor and critic Adam epsilon", bounds=POSITIVE)
    ac_grad_clip: float = setting(100.0, "actor and critic gradient-norm clip", bounds=POSITIVE)
    horizon: int = setting(15, "imagination steps per actor-critic update", bounds=COUNT)
    imag_last: int = setting(
        0, "imagine from the last K posterior states of each training sequence only (DreamerV3's imag_last); "
        "0: from every state (the paper)", bounds=NONNEG)
    discount: float = setting(0.997, "1 - 1/333, DreamerV3", bounds="(0, 1]")
    lambda_: float = setting(0.95, "lambda of the lambda-returns", bounds="[0, 1]")
    entropy: float = setting(3e-4, "actor entropy bonus (scale of normalised returns)", bounds=NONNEG)
    slow_critic_fraction: float = setting(0.02, "EMA rate of the slow (target) critic", bounds="(0, 1]")
    slow_critic_every: int = setting(1, "updates between slow-critic EMA steps", bounds=COUNT)
    retnorm_low: float = setting(5.0, "lower percentile of the return normaliser's range", bounds="[0, 100]")
    retnorm_high: float = setting(95.0, "upper percentile of the return normaliser's range", bounds="[0, 100]")
    retnorm_decay: float = setting(0.99, "EMA decay of the return normaliser's percentiles", bounds="[0, 1)")
    ensemble_size: int = setting(8, "Plan2Explore ensemble members (r_dis = their disagreement)", bounds=">= 2")
    ensemble_units: int | None = setting(
        None, "hidden units of each ensemble member (null: from agent.size)", bounds=COUNT)
    ensemble_layers: int | None = setting(
        None, "hidden layers of each member; None: the model size's (authors' code)", bounds=COUNT)
    ensemble_lr: float = setting(
        1e-4, "the ensemble's Adam: DreamerV3's Plan2Explore expl_opt (lr 1e-4, eps 1e-5, clip 100)", bounds=POSITIVE)
    ensemble_eps: float = setting(1e-5, "ensemble Adam epsilon", bounds=POSITIVE)
    ensemble_grad_clip: float = setting(100.0, "ensemble gradient-norm clip", bounds=POSITIVE)
    batch_size: int = setting(16, "sequences per training batch (B)", bounds=COUNT)
    batch_length: int = setting(64, "steps per training sequence (T)", bounds=">= 2")
    train_ratio: float = setting(512.0, "replayed steps per policy step", bounds=POSITIVE)
    device: str = setting("auto", "auto | cpu | cuda | cuda:N")
    threads: int | None = setting(None, "torch intra-op threads; None keeps torch's default", bounds=COUNT)
    # auto: bf16 where this machine multiplies bf16 natively (measured once per machine), else fp32
    precision: Literal["auto", "fp32", "bf16"] = setting(
        "fp32", "fp32 | bf16 (autocast) | auto (bf16 only where native)")
    compile: Literal[False, True, "auto"] = setting(
        False, "torch.compile the train step's fixed-shape pieces (sensei.agent.compiled): true | false | auto "
        "(on a CPU with a C++ compiler, for a run that plans at least agent.compile_min_updates updates)")
    compile_min_updates: int = setting(
        1000, "agent.compile=auto compiles runs of at least this many updates (compiling costs minutes once)",
        bounds=">= 0")
    compile_pieces: list[str] = setting(factory=lambda: ["world_model", "ensemble", "imagine"],
                                        doc="what agent.compile compiles")
    compile_cache: str | None = setting(None, "inductor's persistent cache; None: $SENSEI_CACHE_DIR/inductor")
    channels_last: bool = setting(True, "NHWC convolutions (about 12% faster on CPU)")
    actor_grad_cont: Literal["backprop", "reinforce"] = setting("backprop", "actor gradient for continuous actions")
    task_heads: list[str] = setting(factory=list, doc="extra twohot heads predicting batch[name] (stop-gradient)")

    def __post_init__(self) -> None:
        fill_sizes(self)


#: The model sizes: ``agent.size`` fills every one of these keys left at null.
SIZES: dict[str, dict[str, int]] = {
    "debug": {"deter": 64, "units": 64, "layers": 1, "cnn_depth": 8, "ensemble_units": 64, "ensemble_layers": 1},
    "tiny": {"deter": 256, "units": 256, "layers": 2, "cnn_depth": 16, "ensemble_units": 256, "ensemble_layers": 2},
    "S": {"deter": 512, "units": 512, "layers": 2, "cnn_depth": 32, "ensemble_units": 512, "ensemble_layers": 2},
    "M": {"deter": 1024, "units": 640, "layers": 3, "cnn_depth": 48, "ensemble_units": 640, "ensemble_layers": 3},
    "L": {"deter": 2048, "units": 768, "layers": 4, "cnn_depth": 64, "ensemble_units": 768, "ensemble_layers": 4},
}


def fill_sizes(agent: AgentConfig) -> None:
    """Fill the model sizes left at null from ``agent.size``, in place (every AgentConfig is made filled)."""
    for name, value in SIZES[agent.size].items():
        if getattr(agent, name) is None:
            setattr(agent, name, value)


@dataclass
class BehaviorConfig:
    """What the acting policy maximises. Symbols as in the paper's eq. r_expl (full form)."""

    name: str = setting("p2e", "a behaviour of sensei.config.behaviors.BEHAVIOR_TABLE (dreamer, p2e, sensei, ...)")
    chi: float = setting(0.0, "weight of the task reward r in the exploration reward")
    beta: float = setting(1.0, "p2e: weight of r_dis  (r_expl = chi * r + beta * r_dis)")
    alpha_explore: float = setting(0.3, "SENSEI explore mode: weight of r_sem")
    beta_explore: float = setting(1.0, "SENSEI explore mode: weight of r_dis")
    alpha_go: float = setting(1.0, "SENSEI go mode: weight of r_sem")
    beta_go: float = setting(0.1, "SENSEI go mode: weight of r_dis")
    quantile: float = setting(0.9, "k of Q_k", bounds="(0, 1)")
    quantile_ema: float = setting(0.99, "EMA decay of the switch's quantile threshold (threshold=quantile)",
                                  bounds="[0, 1)")
    task_policy: bool = setting(False, "also train a task (dreamer) policy on the same world model")
    # Where the paper's text and the authors' code differ (README "Exploration reward"): every key
    # below left at null follows `variant` (sensei.config.variants); each can also be set on its own.
    variant: Literal["offset_free", "authors", "paper"] = setting(
        DEFAULT_VARIANT, "offset_free (default), authors, paper")
    r_dis: Literal["std", "variance"] | None = setting(None, "across members; authors std, paper variance")
    switch_on: Literal["reward", "return"] | None = setting(
        None, "s_t: authors the r_sem return, paper predicted r_sem")
    # standardized: the paper's EMA taken in units of the batch's std about its mean, so that a drifting
    # head level cannot outrun it
    threshold: Literal["scale", "quantile", "standardized"] | None = setting(
        None, "authors max(1, P_k - P_5); paper an EMA of the batch k-quantile; standardized (offset_free) "
              "that EMA in units of the batch's std")
    continuation: Literal["mode", "probability"] | None = setting(
        None, "imagined discount: authors mode, paper prob.")
    # Early phase (off by default): while the r_sem head's spread across imagined states is below this
    # fraction of R_psi's spread on its training data, SENSEI stays in "explore" (quantile thresholds only).
    min_spread: float = setting(
        0.0, "explore-only until the r_sem head's std across states >= this x R_psi's std on D_init", bounds=NONNEG)
    normalize_weights: bool = setting(True, "weights / sum(explore weights), in both variants")
    # The exploration policy's own entropy bonus (a CPU-scale lever, issue 31's gate c): a policy trained on
    # r_sem / r_dis alone can settle on the nearest optimum of R_psi in a few hundred updates; task policies
    # (dreamer, finetuning, task_policy) keep agent.entropy either way.
    entropy: float | None = setting(None, "entropy bonus of the exploration policy; null: agent.entropy",
                                    bounds=NONNEG)
    unimix: float | None = setting(None, "share of uniform mixed into the exploration policy's actions (acting and "
                                          "training; issue 31's gate c); null: agent.unimix", bounds="[0, 1)")


@dataclass
class ReplayConfig:
    """The on-disk replay: what is kept and how the annotation frames are sampled."""

    capacity: int | None = setting(None, "steps kept for sampling; None keeps everything", bounds=COUNT)
    chunk: int = setting(256, "steps per file written to disk", bounds=COUNT)
    frame_every: int = setting(1, "keep the high-resolution annotation frames of every k-th step", bounds=COUNT)
    # Off in DreamerV3 and the paper (uniform sequences). A lever for rare events at small budgets: KeyChest's
    # pickup is ~0.1% of the steps, and a world model trained on uniform batches does not learn it in 4000 updates.
    event_frac: float = setting(
        0.0, "share of each batch's sequences holding a step where the vector observation changed (0: uniform)",
        bounds="[0, 1]")
    # agent.imag_last starts imagination at a sequence's last steps: events there (or ahead) put starts before them.
    event_last: int = setting(
        0, "place each event_frac event in the sequence's last N steps (0: anywhere after its first)",
        bounds=NONNEG)
    event_ahead: int = setting(
        0, "let each event_frac event also lie up to K steps after its sequence's last step", bounds=NONNEG)


@dataclass
class MotifConfig:
    """The distilled semantic reward R_psi used during exploration."""

    checkpoint: str | None = setting(None, "folder written by `sensei distill`")
    normalize: bool | None = setting(
        None, "standardise R_psi with its training-set stats; null: paper yes, authors no")
    clip: float | None = setting(None, "clip r_sem to +-clip; null: authors 100 (MiniHack), paper no clip",
                                 bounds=POSITIVE)
    # Subtract R_psi's training-set mean before clipping: a Bradley-Terry R_psi is defined only up to
    # an additive constant, which otherwise decides how much the agent likes staying alive.
    center: bool | None = setting(
        None, "subtract R_psi's training-set mean; null: offset_free yes, authors/paper no")
    allow_env_mismatch: bool = setting(False, "use a reward model distilled on another env (its metadata's env)")


@dataclass
class RunConfig:
    """The outer loop: length, logging, evaluation and checkpoints."""

    steps: int = setting(1000, "environment steps (summed over parallel envs)", bounds=NONNEG)
    prefill: int = setting(256, "random steps before training starts", bounds=NONNEG)
    log_every: int = setting(
        200, "env steps between metrics records (metrics.jsonl, TensorBoard, the progress line)", bounds=COUNT)
    eval_every: int = setting(0, "0 disables evaluation episodes", bounds=NONNEG)
    eval_episodes: int = setting(1, "episodes per evaluation (run.eval_every)", bounds=COUNT)
    eval_seed: int = setting(10_000, "seed of the first evaluation episode (then +1 per episode; sensei eval too)")
    eval_actions: Literal["mode", "sample"] = setting(
        "mode", "the loop's evaluation takes the task policy's mode, or samples it (as DreamerV3's eval does)")
    checkpoint_every: int = setting(
        500, "env steps between checkpoints (what an interrupted run resumes from)", bounds=COUNT)
    seed: int = setting(0, "seed of torch, numpy, replay sampling and random actions")
    progress: bool = setting(True, "show a progress bar")
    initial_dataset: bool = setting(False, "marks the replay as D_init (set by `sensei collect`)")
    task: str = setting("reward", 'the task reward: "reward" = the env\'s reward, else info["task_rewards"][task]')
    report_every: int = setting(
        0, "env steps between open-loop world-model pictures in the logs; 0 disables")
    logger: Literal["tensorboard", "wandb", "both"] = setting(
        "tensorboard", "wandb needs `pip install 'sensei[wandb]'`")
    wandb_project: str = setting("sensei", "Weights & Biases project (run.logger=wandb or both)")


@dataclass
class DistillConfig:
    """Training R_psi (`sensei distill`); defaults from the paper's table "MOTIF Training" (MiniHack)."""

    epochs: int = setting(
        50, "passes over the training pairs; the epoch with the lowest validation loss is kept", bounds=COUNT)
    batch_size: int = setting(32, "pairs per gradient step", bounds=COUNT)
    lr: float = setting(1e-4, "Adam learning rate", bounds=POSITIVE)
    weight_decay: float = setting(1e-5, "Adam's L2 weight decay", bounds=NONNEG)
    channels_max: int = setting(64, "the conv encoder's width (num_channels_max)", bounds=COUNT)
    pool: int = setting(4, "output size of the adaptive max-pool after the convs", bounds=COUNT)
    use_vector: bool = setting(True, "use the observation 'vector' branch when the steps carry one")
    val_fraction: float = setting(0.1, "share of the pairs held out for validation", bounds="(0, 1)")
    seed: int = setting(0, "split and initialisation seed")
    eval_batch_size: int = setting(256, "pairs per forward pass when evaluating", bounds=COUNT)
    device: str = setting("cpu", "cpu | cuda | cuda:N | auto")
    # The grid searched by `sensei distill --grid` (2 x 3 x 3 x 1 = the paper's 18 combinations).
    grid_batch_size: tuple[int, ...] = setting((32, 64), "batch sizes tried by --grid", bounds=COUNT)
    grid_lr: tuple[float, ...] = setting((1e-4, 3e-5, 1e-5), "learning rates tried by --grid", bounds=POSITIVE)
    grid_weight_decay: tuple[float, ...] = setting((0.0, 1e-5, 1e-4), "weight decays tried by --grid",
                                                   bounds=NONNEG)
    grid_channels_max: tuple[int, ...] = setting((64,), "encoder widths tried by --grid", bounds=COUNT)


@dataclass
class AnnotateConfig:
    """Labelling observation pairs (`sensei annotate`): which pairs, which annotator, how fast."""

    annotator: Literal["openai", "oracle", "transformers"] = setting("openai", "who answers")
    job: str | None = setting(None, "label-store name under RUN/annotations/ (default: the annotator's name)")
    pairs: int = setting(1000, "pairs in the job; asking for more extends it", bounds=COUNT)
    seed: int = setting(0, "pair sampling and presentation-order seed")
    views: list[str] = setting(factory=lambda: ["main"],
                               doc="annotation frames; with two, kept only when both agree")
    train_view: str | None = setting(None, "the frame R_psi trains on (default: the first view)")
    contrastive: float = setting(
        0.0, "PRIVILEGED: share of pairs drawn across the oracle-score threshold", bounds="[0, 1]")
    contrastive_threshold: float = setting(0.0, "oracle score above which a step counts as interesting")
    same_episode: bool = setting(False, "allow both steps of a pair from one episode")
    prompt: str | None = setting(
        None, "robodesk | general | minihack | pokemon | PATH.yaml | PATH.txt (default: the env's)")
    concurrency: int = setting(16, "requests in flight", bounds=COUNT)
    limit: int | None = setting(None, "send at most this many requests in one invocation", bounds=NONNEG)
    model: str = setting("gpt-4o", "model id of an OpenAI-compatible endpoint")
    base_url: str | None = setting(None, "e.g. http://localhost:8000/v1 for vLLM (default: OpenAI)")
    api_key_env: str = setting("OPENAI_API_KEY", "environment variable holding the API key (never stored)")
    temperature: float = setting(0.2, "sampling temperature (paper: 0.2)", bounds=NONNEG)
    detail: Literal["low", "high", "auto"] = setting("low", "image detail sent to the endpoint")
    image_format: Literal["png", "jpeg"] = setting(
        "png", "how frames are sent: png (lossless) or jpeg (smaller, lossy)")
    jpeg_quality: int = setting(90, "JPEG quality 1..95 when image_format is jpeg")
    max_tokens: int | None = setting(None, "reply length cap (default: from the prompt)", bounds=COUNT)
    timeout: float = setting(60.0, "seconds per request attempt", bounds=POSITIVE)
    retries: int = setting(6, "retries on 429 / 5xx / timeouts, with backoff", bounds=NONNEG)
    rate_limit: float | None = setting(None, "requests per second at most", bounds=POSITIVE)
    prices: str | None = setting(None, "YAML/JSON {model: {input: USD/1M, output: USD/1M}}")
    model_path: str | None = setting(None, "transformers: folder of a saved image-text-to-text model")
    device: str = setting("auto", "transformers: auto | cpu | cuda | cuda:N")
    margin: float = setting(0.0, "oracle: scores this close are a tie (answer 2)", bounds=NONNEG)
    progress: bool = setting(True, "show a progress bar")


@dataclass
class PipelineConfig:
    """`sensei pipeline`: the length of each stage and the methods compared."""

    collect_steps: int = setting(5000, "env steps of the initial Plan2Explore dataset D_init", bounds=COUNT)
    explore_steps: int = setting(5000, "env steps of each exploration run", bounds=COUNT)
    finetune_steps: int = setting(2000, "env steps of each downstream run; 0 skips finetuning", bounds=NONNEG)
    baselines: list[str] = setting(factory=lambda: ["p2e"], doc="behaviours explored beside sensei")
    seeds: list[int] = setting(factory=lambda: [0], doc="seeds of the exploration and finetuning runs")
    task: str = setting("reward", 'downstream task: "reward" (the env\'s) or a name in info["task_rewards"]')


@dataclass
class BaselineConfig:
    """Model-free baselines from Stable-Baselines3 (``behavior.name`` = ppo | rnd; see sensei.baselines).

    PPO defaults are SB3's Atari settings; RND follows Burda et al. 2018 (target and predictor
    nets, observations whitened and clipped, r_int divided by a running std of discounted
    intrinsic returns). The PPO reward of ``rnd`` is ``rnd_ext_coef * r + rnd_int_coef * r_int``;
    the SENSEI paper's RND baseline (Suppl., baselines) uses the intrinsic reward only.
    """

    n_steps: int = setting(128, "rollout length per env copy between PPO updates")
    batch_size: int = setting(256, "PPO (and RND predictor) minibatch")
    n_epochs: int = setting(4, "PPO passes over each rollout")
    learning_rate: float = setting(2.5e-4, "PPO learning rate (Adam)")
    gamma: float = setting(0.99, "PPO discount")
    gae_lambda: float = setting(0.95, "lambda of PPO's generalised advantage estimate")
    clip_range: float = setting(0.1, "PPO's policy-ratio clip")
    ent_coef: float = setting(0.01, "PPO entropy bonus")
    vf_coef: float = setting(0.5, "PPO value-loss weight")
    max_grad_norm: float = setting(0.5, "PPO gradient-norm clip")
    cnn_features: int = setting(256, "output width of the policy's NatureCNN on the 64x64 image")
    use_vector: bool = setting(True, 'also feed obs["vector"] (when the env has one) to the policy')
    rnd_ext_coef: float = setting(0.0, "weight of the task reward r (RND paper: 2.0)")
    rnd_int_coef: float = setting(1.0, "weight of the normalised intrinsic reward r_int")
    rnd_gamma: float = setting(0.99, "discount of the intrinsic returns whose running std normalises r_int")
    rnd_episodic: bool = setting(
        False, "PPO sees episode ends (RND paper: the intrinsic return runs on across them)")
    rnd_lr: float = setting(1e-4, "RND predictor learning rate (Adam)")
    rnd_features: int = setting(512, "output width of the target and predictor nets")
    rnd_update_proportion: float = setting(1.0, "share of each rollout's steps the predictor trains on")
    rnd_obs_clip: float = setting(5.0, "whitened observations are clipped to +-this")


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

#: The section dataclass of each section name.
SECTIONS: dict[str, type[Any]] = {f.name: typing.get_type_hints(Config)[f.name] for f in dataclasses.fields(Config)}
_TYPES: dict[str, dict[str, Any]] = {name: typing.get_type_hints(cls) for name, cls in SECTIONS.items()}


def all_keys() -> list[str]:
    """Every valid dotted key, e.g. ``agent.deter``."""
    return [f"{name}.{f.name}" for name, cls in SECTIONS.items() for f in dataclasses.fields(cls)]


def find_field(key: str) -> dataclasses.Field[Any] | None:
    """The dataclass field of the dotted ``key`` (``section.name``), or None when there is none."""
    section, _, name = key.partition(".")
    cls = SECTIONS.get(section)
    if cls is None or "." in name:
        return None
    return next((f for f in dataclasses.fields(cls) if f.name == name), None)


def field_type(key: str) -> Any:
    """The declared type of the dotted ``key`` (a known key), e.g. ``int | None``."""
    section, name = key.split(".")
    return _TYPES[section][name]
