"""SENSEI's variants as data, in the config layer (torch-free).

Where the paper's text and the authors' public code differ, ``behavior.variant`` picks a
consistent set of answers (README "Exploration reward"). Each point is also a config key of
its own; a key left at ``null`` follows the variant, a key set explicitly stays as set.

The config stores the keys as given (null = follows), so ``behavior.variant`` is the single
source of truth: :func:`resolve_variant` is a pure function applied where the values are
read (the agent, the trainer's R_psi scorer), and changing the variant on any config — fresh,
loaded from a run folder, or a base with presets on top — changes every key that follows it.
"""

from __future__ import annotations

import copy
from typing import Any

from sensei.config.schema import DEFAULT_VARIANT, Config

VARIANTS: dict[str, dict[str, Any]] = {
    # The default: the authors' r_dis, continuation and raw clipped R_psi with the paper's switch.
    # R_psi is centred on its training-set mean (not scaled), which removes its arbitrary offset
    # from everything downstream (the switch, and the value of staying alive under `mode`).
    "offset_free": {"behavior.r_dis": "std", "behavior.switch_on": "reward", "behavior.threshold": "standardized",
                    "behavior.continuation": "mode", "motif.normalize": False, "motif.center": True,
                    "motif.clip": 100.0},
    # The authors' public code: Plan2Explore's std of one-hot sample predictions, the switch on the
    # r_sem critic's return against a percentile normaliser's scale, raw R_psi clipped per env
    # (MiniHack 100; the Robodesk presets set 200), the continue head's mode in imagination.
    "authors": {"behavior.r_dis": "std", "behavior.switch_on": "return", "behavior.threshold": "scale",
                "behavior.continuation": "mode", "motif.normalize": False, "motif.center": False,
                "motif.clip": 100.0},
    # The paper's text: the variance of its r^dis equation, s_t the predicted r_sem of the next
    # state, Q_k an EMA of the batch k-quantile, R_psi standardised; on the continuation it is
    # silent, so DreamerV3's default (the probability).
    "paper": {"behavior.r_dis": "variance", "behavior.switch_on": "reward", "behavior.threshold": "quantile",
              "behavior.continuation": "probability", "motif.normalize": True, "motif.center": False,
              "motif.clip": None},
}
VARIANT_NAMES = tuple(VARIANTS)
#: Every key a variant decides.
VARIANT_KEYS = tuple(VARIANTS[DEFAULT_VARIANT])


def _get(cfg: Config, key: str) -> Any:
    section, name = key.split(".")
    return getattr(getattr(cfg, section), name)


def _set(cfg: Config, key: str, value: Any) -> None:
    section, name = key.split(".")
    setattr(getattr(cfg, section), name, value)


def variant_values(cfg: Config) -> dict[str, Any]:
    """{key: value} of every variant key as the run uses it: the explicit value, else the variant's."""
    table = VARIANTS[cfg.behavior.variant]
    return {key: table[key] if _get(cfg, key) is None else _get(cfg, key) for key in VARIANT_KEYS}


def following_keys(cfg: Config) -> tuple[str, ...]:
    """The variant keys left at null, i.e. decided by ``behavior.variant``."""
    return tuple(key for key in VARIANT_KEYS if _get(cfg, key) is None)


def resolve_variant(cfg: Config) -> Config:
    """A copy of ``cfg`` with every variant key left at null filled from ``behavior.variant`` (pure)."""
    out = copy.deepcopy(cfg)
    for key, value in variant_values(cfg).items():
        _set(out, key, value)
    return out


def unresolve_variant(cfg: Config) -> Config:
    """In place, for configs written before variant keys were stored as null: set back to null every
    variant key equal to its variant's value (it follows the variant).

    Such configs hold every key filled in (a config with any variant key at null is of the new
    form and left alone): a value equal to the variant's is read as following it, so a later change
    of ``behavior.variant`` on such a config changes it too.
    """
    table = VARIANTS[cfg.behavior.variant]
    if any(_get(cfg, key) is None for key in VARIANT_KEYS if key != "motif.center"):
        return cfg  # the new form (motif.center is new: old configs hold it at null)
    for key in VARIANT_KEYS:
        if _get(cfg, key) is not None and _get(cfg, key) == table[key]:
            _set(cfg, key, None)
    return cfg


def reward_options(cfg: Config) -> dict[str, Any]:
    """How a run scores frames with R_psi: ``{normalize, center, clip}`` for ``RewardModel.score``."""
    values = variant_values(cfg)
    return {"normalize": bool(values["motif.normalize"]), "center": bool(values["motif.center"]),
            "clip": values["motif.clip"]}


def describe_variant(cfg: Config) -> str:
    """``behavior.variant=X: k=v, ...`` of the keys following the variant, and the explicit ones."""
    values, follow = variant_values(cfg), set(following_keys(cfg))
    text = f"behavior.variant={cfg.behavior.variant}: " + ", ".join(
        f"{k}={values[k]}" for k in VARIANT_KEYS if k in follow)
    explicit = [f"{k}={values[k]}" for k in VARIANT_KEYS if k not in follow]
    return text + (f"; set explicitly: {', '.join(explicit)}" if explicit else "")
