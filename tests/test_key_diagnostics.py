"""The gate-c diagnostics of benchmarks/: the open-loop key check reads the step where the real pickup happened."""

import importlib.util
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]


def _load(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class _CountingModel:
    """A world model whose state counts the "pick up" actions (action 0) taken: its prior says "holding the
    key" from the step whose action is the pickup on, exactly when the check indexes actions as observe does."""

    def __init__(self):
        self.rssm = SimpleNamespace(
            observe=lambda embed, action, is_first: (embed, embed, None),
            dynamics=lambda d, z, action: d + action[:, :1],
            prior=lambda d: d, sample=lambda p: p)

    def embed(self, data):
        return data["vector"].float()

    def feat(self, d, z):
        return d

    def vector_decoder(self, feat):
        return (feat - 0.5) * 20.0

    def predict(self, name, feat):
        return feat[..., 0] * 10.0


def _episode(length, pickup):
    flag = (np.arange(length) >= pickup).astype(np.float32)[:, None]
    action = np.zeros((length, 2), np.float32)
    action[:, 1] = 1.0
    action[pickup] = [1.0, 0.0]  # the move onto the key: the action *before* observation ``pickup``
    values = {"vector": flag, "action": action, "is_first": np.arange(length) == 0, "r_sem": flag[:, 0] * 10.0,
              "reward": np.zeros(length, np.float32), "is_terminal": np.zeros(length, bool),
              "cells": np.zeros((length, 5, 5), np.uint8)}
    return SimpleNamespace(values=values)


def test_the_open_loop_check_counts_a_pickup_the_prior_predicts_with_the_real_actions_and_not_a_blind_one():
    check = _load("wm_key_check").check
    held = [_episode(60, 25), _episode(60, 40)]
    with torch.no_grad():
        for ctx in (1, 5):
            result = check(_CountingModel(), held, "cells", ctx=ctx, after=10, samples=4)
            assert result["pickups"] == 2
            assert result["vec_at"] == 1.0 and result["vec_keep"] == 1.0 and result["rsem_keep"] == 1.0
            assert result["held_keep"] == 1.0 and result["post_err_key"] == 0.0

    class Blind(_CountingModel):  # a prior that never turns the flag on, though the posterior reads it
        def vector_decoder(self, feat):
            return (feat - 1.5) * 20.0

    blind = check(Blind(), held, "cells", ctx=1, after=10, samples=4)
    assert blind["vec_at"] == 0.0 and blind["vec_keep"] == 0.0 and blind["held_keep"] == 0.0
