"""``agent.compile``: the fixed-shape pieces of the train step through ``torch.compile`` (inductor).

What is compiled (:data:`PIECES`) are the forward passes that repeat with the same shapes every
update and whose backward AOTAutograd compiles with them: the world-model loss (encoder, RSSM
observe loop, decoder, heads), the ensemble loss, the imagination rollout, and each actor-critic's
lambda-returns, actor loss and critic loss (``actor_critic``). The optimiser
steps, the return normalisers' EMA updates and SENSEI's switch stay eager (they are cheap and
full of Python state). The agent calls the pieces through :class:`StepFunctions`, chosen once
when it is built. On a CPU, inductor's C++ backend needs a C++ compiler; without one the
agent warns once and runs eagerly.

Compiling costs minutes on a 2-core CPU, so the compiled graphs are cached on disk
(inductor's FX-graph cache and AOTAutograd cache, in ``agent.compile_cache`` or
``$SENSEI_CACHE_DIR/inductor``): a resumed run, or a second run with the same shapes, loads
them instead of compiling again. ``benchmarks/compile_step.py`` measures each piece.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from sensei.agent.actor_critic import ActorCritic
from sensei.agent.ensemble import Ensemble
from sensei.agent.world_model import WorldModel
from sensei.errors import ConfigError, warn

PIECES = ("world_model", "ensemble", "imagine", "actor_critic")


def compiler_available() -> bool:
    """Whether inductor's CPU backend can build kernels here (a C++ compiler on PATH or in $CXX)."""
    cxx = os.environ.get("CXX")
    return bool((cxx and shutil.which(cxx)) or shutil.which("g++") or shutil.which("c++") or shutil.which("clang++"))


def configure_cache(directory: str | os.PathLike | None = None) -> Path:
    """Point inductor's persistent caches at ``directory``; returns the directory used.

    Without ``directory`` (``agent.compile_cache`` unset): a ``$TORCHINDUCTOR_CACHE_DIR`` of the
    user's own, else ``$SENSEI_CACHE_DIR/inductor``. torch writes its own default
    (``/tmp/torchinductor_<user>``) into ``$TORCHINDUCTOR_CACHE_DIR`` as soon as anything imports
    dynamo (building a ``torch.optim.Adam`` does), so that value is not taken for the user's choice:
    a ``setdefault`` here had left every compile in ``/tmp``.
    """
    from sensei.agent.precision import cache_dir

    current = os.environ.get("TORCHINDUCTOR_CACHE_DIR")
    if directory:
        path = Path(directory)
    elif current and os.path.abspath(current) != os.path.abspath(_torch_default_cache()):
        path = Path(current)
    else:
        path = cache_dir() / "inductor"
    path = path.expanduser().resolve()
    path.mkdir(parents=True, exist_ok=True)
    os.environ["TORCHINDUCTOR_CACHE_DIR"] = str(path)  # read by inductor at every cache lookup
    os.environ.setdefault("TORCHINDUCTOR_FX_GRAPH_CACHE", "1")
    os.environ.setdefault("TORCHINDUCTOR_AUTOGRAD_CACHE", "1")
    try:
        import torch._inductor.config as inductor_config

        inductor_config.fx_graph_cache = True
        if hasattr(inductor_config, "autograd_cache"):
            inductor_config.autograd_cache = True
    except Exception:  # noqa: BLE001 - an older torch without these knobs: the env vars still apply
        pass
    return path


def _torch_default_cache() -> str:
    """The directory torch falls back to (and writes into $TORCHINDUCTOR_CACHE_DIR) when none is set."""
    try:
        from torch._inductor.runtime.cache_dir_utils import default_cache_dir
    except ImportError:  # another torch layout: only an unset variable counts as "not chosen"
        return ""
    return default_cache_dir()


def decide(setting: bool | str, device: torch.device, planned_updates: int | None, min_updates: int
           ) -> tuple[bool, str]:
    """Whether ``agent.compile=setting`` compiles, and why (one line for the run's log).

    ``auto`` compiles on a CPU with a C++ compiler when the run plans at least ``min_updates``
    updates: the first start compiles for minutes (6 at the ``cpu-task`` shapes on a 2-core CPU;
    a resumed start loads the cache in ~20 s), which only a long run earns back, and only where a
    compiled update is faster. Measured in fp32 on an AMD EPYC it is not (0-8%, within noise;
    benchmarks/README.md "Compiled train step"), so the default is ``false``; ``auto`` is for
    machines where compiling pays (bf16 on AMX, whose update is bound by per-element work). On
    CUDA ``auto`` stays eager until ``benchmarks/gpu.py`` has measured compiling there; an agent
    built outside a run (no planned length) is eager under ``auto``.
    """
    if setting is True or setting is False:
        return setting, f"agent.compile={str(setting).lower()}"
    if device.type != "cpu":
        return False, f"agent.compile=auto: eager on {device.type} (compiling is measured on CPUs only)"
    if planned_updates is None:
        return False, "agent.compile=auto: eager (no planned run length)"
    if planned_updates < min_updates:
        return False, (f"agent.compile=auto: eager ({planned_updates} updates planned < "
                       f"agent.compile_min_updates={min_updates})")
    if not compiler_available():
        return False, "agent.compile=auto: eager (no C++ compiler for inductor's CPU backend)"
    return True, f"agent.compile=auto: compiling ({planned_updates} updates planned >= {min_updates})"


@dataclass(frozen=True)
class StepFunctions:
    """The functions one train step calls: each module's own method, or its ``torch.compile``d version.

    The agent chooses them once when it is built (:func:`step_functions`) and calls them from here; the
    modules' methods stay what they are (nothing is patched onto a live object). ``compiled``: the pieces
    of :data:`PIECES` whose functions are compiled. The actor-critic functions are keyed by the agent's
    name for each actor-critic (``expl_ac``, ``task_ac``).
    """

    world_model_loss: Callable[..., Any]
    ensemble_loss: Callable[..., Any] | None
    imagine: Callable[..., Any]
    returns: dict[str, Callable[..., Any]]
    actor_loss: dict[str, Callable[..., Any]]
    critic_loss: dict[str, Callable[..., Any]]
    compiled: tuple[str, ...] = ()


def step_functions(world_model: WorldModel, ensemble: Ensemble | None, actor_critics: dict[str, ActorCritic],
                   pieces: tuple[str, ...] = (), cache: str | None = None,
                   device: torch.device | None = None) -> StepFunctions:
    """The train step's functions with ``pieces`` compiled (none: every one eager); none compiled, with one
    warning, where no C++ compiler is found for a CPU run."""
    unknown = sorted(set(pieces) - set(PIECES))
    if unknown:
        raise ConfigError(f"agent.compile_pieces: unknown piece(s) {', '.join(unknown)}; known: {', '.join(PIECES)}")
    if pieces and (device is None or device.type == "cpu") and not compiler_available():
        warn("agent.compile=true but no C++ compiler (g++, c++, clang++ or $CXX) was found for inductor's CPU "
             "backend; running eagerly (install g++ to compile)")
        pieces = ()
    if pieces:
        configure_cache(cache)
    wanted = set(pieces) if ensemble is not None else set(pieces) - {"ensemble"}

    def chosen(piece: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        return torch.compile(fn, dynamic=False) if piece in wanted else fn

    return StepFunctions(
        world_model_loss=chosen("world_model", world_model.loss),
        ensemble_loss=chosen("ensemble", ensemble.loss) if ensemble is not None else None,
        imagine=chosen("imagine", world_model.imagine),
        returns={name: chosen("actor_critic", ac.returns) for name, ac in actor_critics.items()},
        actor_loss={name: chosen("actor_critic", ac.actor_loss) for name, ac in actor_critics.items()},
        critic_loss={name: chosen("actor_critic", ac.critic_loss) for name, ac in actor_critics.items()},
        compiled=tuple(piece for piece in PIECES if piece in wanted))
