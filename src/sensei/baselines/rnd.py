"""Random Network Distillation (Burda et al. 2018) as a reward wrapper around SB3 vector envs.

A fixed random *target* net f and a trained *predictor* f_hat map the whitened next
observation to ``rnd_features`` numbers; the intrinsic reward is the prediction error
``r_int = mean((f_hat(x) - f(x))^2)``, divided by a running std of the discounted intrinsic
return (non-episodic, discount ``rnd_gamma``), as in the RND paper. Observations are whitened
per pixel by a running mean/std and clipped to ``+-rnd_obs_clip``. The predictor trains at the
end of every PPO rollout (``n_steps`` vector steps) on the rollout's observations. PPO then
maximises ``rnd_ext_coef * r + rnd_int_coef * r_int`` with one value head over the mixed
reward. The RND paper keeps two heads, an episodic one for r and a non-episodic one for
r_int; SB3's PPO has one, so the mixed return is non-episodic (episode ends are hidden from
PPO; the envs reset as usual) unless ``rnd_episodic``. With the SENSEI paper's setting
(``rnd_ext_coef = 0``, intrinsic reward only) this is exactly the RND paper's treatment.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from torch import Tensor, nn

from sensei.config import BaselineConfig


def _conv_trunk(channels: int) -> nn.Sequential:
    """The RND paper's convolutions (32x8/4, 64x4/2, 64x3/1, leaky ReLU); 64x64 -> 64x4x4."""
    return nn.Sequential(
        nn.Conv2d(channels, 32, 8, stride=4), nn.LeakyReLU(),
        nn.Conv2d(32, 64, 4, stride=2), nn.LeakyReLU(),
        nn.Conv2d(64, 64, 3, stride=1), nn.LeakyReLU(),
        nn.Flatten(),
    )


class RNDNets(nn.Module):
    """Target f (random, frozen) and predictor f_hat (two more dense layers), paper sizes."""

    def __init__(self, image_shape: tuple[int, int, int], features: int = 512):
        super().__init__()
        channels, height, width = image_shape
        with torch.no_grad():
            flat = _conv_trunk(channels)(torch.zeros(1, channels, height, width)).shape[1]
        self.target = nn.Sequential(_conv_trunk(channels), nn.Linear(flat, features))
        self.predictor = nn.Sequential(
            _conv_trunk(channels), nn.Linear(flat, 512), nn.ReLU(), nn.Linear(512, 512), nn.ReLU(),
            nn.Linear(512, features))
        for module in self.modules():
            if isinstance(module, (nn.Conv2d, nn.Linear)):
                nn.init.orthogonal_(module.weight, gain=np.sqrt(2))
                nn.init.zeros_(module.bias)
        self.target.requires_grad_(False)

    def error(self, obs: Tensor) -> Tensor:
        """Per-sample prediction error ``mean_k (f_hat(x)_k - f(x)_k)^2``; obs: (B, C, H, W) whitened."""
        with torch.no_grad():
            target = self.target(obs)
        return (self.predictor(obs) - target).pow(2).mean(-1)


class RNDReward(VecEnvWrapper):
    """Replaces the reward of a vector env by ``ext_coef * r + int_coef * r_int`` and trains the predictor.

    ``train_every``: vector steps between predictor updates (the PPO rollout length). Each
    finished episode's ``info["sensei_episode"]`` record gains ``r_int``, its summed
    normalised intrinsic reward. :meth:`stats` returns the means since the last call.
    """

    def __init__(self, venv: VecEnv, cfg: BaselineConfig, train_every: int, seed: int = 0,
                 device: torch.device | str = "cpu"):
        super().__init__(venv)
        self.cfg = cfg
        self.train_every = int(train_every)
        self.device = torch.device(device)
        height, width, channels = venv.observation_space["image"].shape
        self.image_shape = (channels, height, width)
        with torch.random.fork_rng(devices=[]):  # the caller's torch stream untouched
            torch.manual_seed(seed)  # the target net is a fixed function of the seed
            self.nets = RNDNets(self.image_shape, cfg.rnd_features).to(self.device)
        self.optimizer = torch.optim.Adam(self.nets.predictor.parameters(), lr=cfg.rnd_lr)
        self.obs_rms = RunningMeanStd(shape=self.image_shape)
        self.ret_rms = RunningMeanStd(shape=())
        self.rng = np.random.default_rng(seed)
        self._int_return = np.zeros(self.num_envs)
        self._episode_r_int = np.zeros(self.num_envs)
        self._buffer: list[np.ndarray] = []
        self._sums: dict[str, float] = {}
        self._counts: dict[str, int] = {}

    def reset(self):
        self._episode_r_int[:] = 0.0
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        next_images = obs["image"].copy()
        for i, done in enumerate(dones):
            if done:  # the vector env already reset; r_int belongs to the terminal observation
                next_images[i] = infos[i]["terminal_observation"]["image"]
        images = next_images.transpose(0, 3, 1, 2)  # (N, C, H, W) uint8
        self.obs_rms.update(images.astype(np.float64))
        r_int = self._error(images)
        self._int_return = self._int_return * self.cfg.rnd_gamma + r_int
        self.ret_rms.update(self._int_return)
        r_int_norm = r_int / np.sqrt(self.ret_rms.var + 1e-8)
        mixed = (self.cfg.rnd_ext_coef * rewards + self.cfg.rnd_int_coef * r_int_norm).astype(np.float32)
        self._episode_r_int += r_int_norm
        for i, done in enumerate(dones):
            if done:
                if "sensei_episode" in infos[i]:
                    infos[i]["sensei_episode"]["r_int"] = float(self._episode_r_int[i])
                self._episode_r_int[i] = 0.0
        self._add_stat("rnd/r_int_raw", float(r_int.mean()))
        self._add_stat("rnd/r_int", float(r_int_norm.mean()))
        self._buffer.append(images)
        if len(self._buffer) >= self.train_every:
            self._train_predictor()
        # Non-episodic by default, as in the RND paper: PPO's returns run on across episode ends
        # (the envs still reset), so ending an episode never cuts off the intrinsic reward.
        return obs, mixed, dones if self.cfg.rnd_episodic else np.zeros_like(dones), infos

    def _whiten(self, images: np.ndarray) -> Tensor:
        mean = torch.as_tensor(self.obs_rms.mean, dtype=torch.float32, device=self.device)
        std = torch.as_tensor(np.sqrt(self.obs_rms.var), dtype=torch.float32, device=self.device)
        x = torch.as_tensor(images, dtype=torch.float32, device=self.device)
        clip = self.cfg.rnd_obs_clip
        return ((x - mean) / (std + 1e-8)).clamp(-clip, clip)

    def _error(self, images: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.nets.error(self._whiten(images)).cpu().numpy().astype(np.float64)

    def _train_predictor(self) -> None:
        """``n_epochs`` passes of minibatch Adam over the rollout's observations (a random share of them)."""
        data = np.concatenate(self._buffer)
        self._buffer.clear()
        keep = self.rng.random(len(data)) < self.cfg.rnd_update_proportion
        data = data[keep] if keep.any() else data
        batch = max(1, min(self.cfg.batch_size, len(data)))
        for _ in range(self.cfg.n_epochs):
            order = self.rng.permutation(len(data))
            for start in range(0, len(data), batch):
                loss = self.nets.error(self._whiten(data[order[start:start + batch]])).mean()
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
                self._add_stat("train/rnd/loss", float(loss.detach()))

    def _add_stat(self, key: str, value: float) -> None:
        self._sums[key] = self._sums.get(key, 0.0) + value
        self._counts[key] = self._counts.get(key, 0) + 1

    def stats(self) -> dict[str, float]:
        """Means of the logged RND quantities since the last call (``rnd/*``, ``train/rnd/loss``)."""
        out = {k: v / self._counts[k] for k, v in self._sums.items()}
        self._sums.clear()
        self._counts.clear()
        return out

    def state_dict(self) -> dict[str, Any]:
        """Everything a resumed run needs: nets, optimiser, normalisers, the intrinsic return."""
        return {"nets": self.nets.state_dict(), "optimizer": self.optimizer.state_dict(),
                "obs_rms": (self.obs_rms.mean, self.obs_rms.var, self.obs_rms.count),
                "ret_rms": (self.ret_rms.mean, self.ret_rms.var, self.ret_rms.count),
                "int_return": self._int_return.copy(), "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (the env count must match)."""
        self.nets.load_state_dict(state["nets"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.obs_rms.mean, self.obs_rms.var, self.obs_rms.count = state["obs_rms"]
        self.ret_rms.mean, self.ret_rms.var, self.ret_rms.count = state["ret_rms"]
        self._int_return = np.asarray(state["int_return"], dtype=np.float64).copy()
        self.rng.bit_generator.state = state["rng"]
