"""Several env copies stepped together, in this process or one subprocess each.

Unlike gymnasium's vector envs this keeps one ``info`` dict per env (the contract's nested
``interactions``/``frames`` stay as they are) and never auto-resets: the run loop sees the
terminal step, stores it, and calls :meth:`VectorEnv.reset_one`.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sensei.envs.base import ContractEnv


def _worker(conn, factory) -> None:
    env = None
    try:
        env = factory()
        conn.send(("ok", _describe(env)))
        while True:
            cmd, arg = conn.recv()
            if cmd == "step":
                conn.send(("ok", env.step(arg)))
            elif cmd == "reset":
                conn.send(("ok", env.reset(seed=arg)))
            elif cmd == "close":
                conn.send(("ok", None))
                break
    except (EOFError, KeyboardInterrupt):
        pass
    except Exception:  # noqa: BLE001 - sent to the parent, which re-raises it
        conn.send(("error", traceback.format_exc()))
    finally:
        if env is not None:
            env.close()


def _describe(env: ContractEnv) -> dict[str, Any]:
    return dict(
        observation_space=env.observation_space,
        action_space=env.action_space,
        interaction_names=tuple(env.interaction_names),
        frame_names=tuple(env.frame_names),
        task_names=tuple(env.task_names),
    )


class VectorEnv:
    """``num`` copies of one env; ``parallel=True`` runs each in a subprocess."""

    def __init__(self, factories: Sequence[Callable[[], ContractEnv]], parallel: bool = False):
        self.parallel = parallel and len(factories) > 1
        self.num = len(factories)
        if self.parallel:
            ctx = mp.get_context("spawn")
            self._conns, self._procs = [], []
            for factory in factories:
                parent, child = ctx.Pipe()
                proc = ctx.Process(target=_worker, args=(child, factory), daemon=True)
                proc.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
            descs = [self._recv(i) for i in range(self.num)]
        else:
            self._envs = [factory() for factory in factories]
            descs = [_describe(env) for env in self._envs]
        desc = descs[0]
        self.observation_space = desc["observation_space"]
        self.action_space = desc["action_space"]
        self.interaction_names = desc["interaction_names"]
        self.frame_names = desc["frame_names"]
        self.task_names = desc["task_names"]

    def _recv(self, i: int):
        status, payload = self._conns[i].recv()
        if status == "error":
            raise RuntimeError(f"env worker {i} failed:\n{payload}")
        return payload

    def reset_one(self, i: int, seed: int | None = None) -> tuple[dict, dict]:
        """Reset env ``i``; returns ``(obs, info)``."""
        if self.parallel:
            self._conns[i].send(("reset", seed))
            return self._recv(i)
        return self._envs[i].reset(seed=seed)

    def step(self, actions: Sequence[Any]) -> list[tuple[dict, float, bool, bool, dict]]:
        """Step every env with its action; returns one ``(obs, r, term, trunc, info)`` each."""
        if self.parallel:
            for conn, action in zip(self._conns, actions):
                conn.send(("step", action))
            return [self._recv(i) for i in range(self.num)]
        return [env.step(action) for env, action in zip(self._envs, actions)]

    def close(self) -> None:
        """Stop the workers (or close the envs)."""
        if self.parallel:
            for conn, proc in zip(self._conns, self._procs):
                try:
                    conn.send(("close", None))
                    conn.recv()
                except (BrokenPipeError, EOFError, OSError):
                    pass
                proc.join(timeout=5)
                if proc.is_alive():
                    proc.terminate()
        else:
            for env in self._envs:
                env.close()


def stack_obs(obs_list: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """List of per-env observation dicts -> dict of arrays with a leading env axis."""
    return {key: np.stack([obs[key] for obs in obs_list]) for key in obs_list[0]}
