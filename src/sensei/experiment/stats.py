"""The statistics of an experiment's report: intervals over seeds and the probability of improvement (rliable).

With >= 3 seeds an interval is rliable's 95% percentile bootstrap of the mean (with 3 seeds its ends are the
lowest and the highest seed: every resample of one seed three times is 1 in 27), with 2 the mean ± one
standard error, with 1 the value alone.
"""

from __future__ import annotations

import warnings

import numpy as np

BOOTSTRAP_REPS = 2000
MIN_SEEDS_FOR_CI = 3


def _bootstrap(score_dict: dict, func, seed: int):
    """``rliable``'s percentile-bootstrap interval estimates (95%), reproducible by ``seed``."""
    from rliable import library as rly

    with warnings.catch_warnings():  # arch deprecates the RandomState that rliable hands it
        warnings.simplefilter("ignore", FutureWarning)
        return rly.get_interval_estimates(score_dict, func, reps=BOOTSTRAP_REPS,
                                          random_state=np.random.RandomState(seed))


def interval(values: np.ndarray, seed: int = 0) -> tuple[float, float, float, str]:
    """(mean, low, high, kind) over seeds: 95% bootstrap CI with >= 3 seeds, else ± one s.e.; kind
    ``one`` for a single seed (no spread at all)."""
    values = np.asarray(values, float)
    mean = float(values.mean())
    if len(values) < 2:
        return mean, mean, mean, "one"
    if len(values) >= MIN_SEEDS_FOR_CI:
        _, cis = _bootstrap({"m": values[:, None]}, lambda x: np.array([np.mean(x)]), seed)
        return mean, float(cis["m"][0, 0]), float(cis["m"][1, 0]), "ci95"
    se = float(np.std(values, ddof=1) / np.sqrt(len(values)))
    return mean, mean - se, mean + se, "se"


def probability_of_improvement(x: np.ndarray, y: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    """P(X > Y) over seed pairs (ties count half) with a 95% bootstrap interval (``rliable``)."""
    from rliable import metrics

    x, y = np.asarray(x, float)[:, None], np.asarray(y, float)[:, None]
    point, cis = _bootstrap({"p": [x, y]}, lambda a, b: np.array([metrics.probability_of_improvement(a, b)]), seed)
    return float(point["p"][0]), float(cis["p"][0, 0]), float(cis["p"][1, 0])


def fmt(mean: float, low: float, high: float, kind: str, spec: str = ".1f") -> str:
    """``mean [low, high]`` (ci95), ``mean ± half-width`` or, for one seed, the value, each number as ``spec``
    (".3g" for rates and standardised rewards, which are small numbers)."""
    if kind == "one":  # one seed: a value, not an interval ("± 0.0" would claim a spread of zero)
        return f"{mean:{spec}}"
    if kind == "ci95":
        return f"{mean:{spec}} [{low:{spec}}, {high:{spec}}]"
    return f"{mean:{spec}} ± {mean - low:{spec}}"
