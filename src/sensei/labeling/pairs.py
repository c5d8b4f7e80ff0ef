"""Sampling observation pairs from a collected run folder (D_init).

Only steps whose annotation frames were kept (``replay.frame_every``) and that have every requested
view can be paired. By default both steps are drawn uniformly, from different episodes, and a
pair whose two frames are byte-identical is skipped (the VLM could only answer "both").

The optional *contrastive* mode uses the privileged ``oracle_score``: a share of the pairs
joins one step above a threshold with one at or below it. The authors pre-filtered their
Robodesk pairs this way to cap the dataset at 200K pairs; it injects oracle knowledge into the
dataset, so results obtained with it are not "zero-knowledge" and should say so.

Sampling is a seeded stream: the first N pairs of a request for M > N pairs are the N pairs,
so a job can be extended by asking for more.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass

import numpy as np

from sensei.data.reader import iter_chunks
from sensei.errors import SenseiError


@dataclass(frozen=True)
class PairRef:
    """Two steps to compare (canonical order a, b) and whether b is shown first."""

    ref_a: str
    ref_b: str
    episode_a: int
    step_a: int
    episode_b: int
    step_b: int
    swapped: bool


@dataclass
class StepIndex:
    """The pairable steps of a run: references, episodes, oracle scores and frame hashes."""

    refs: list[str]
    episodes: np.ndarray  # (S,) int64
    steps: np.ndarray  # (S,) int64
    oracle_scores: np.ndarray  # (S,) float32, NaN when the chunk has none
    frame_hashes: list[bytes]  # digest of the first view's frame

    def __len__(self) -> int:
        return len(self.refs)


def index_steps(run_dir: str | os.PathLike, views: tuple[str, ...] = ("main",)) -> StepIndex:
    """Scan the run's replay for steps that have all ``views`` as annotation frames."""
    refs, episodes, steps, scores, hashes = [], [], [], [], []
    for block in iter_chunks(run_dir, keys=("episode", "step", "oracle_score"), views=views):
        score = block.values.get("oracle_score")
        for t in np.flatnonzero(np.logical_and.reduce([block.kept(v) for v in views])):
            refs.append(block.refs[t])
            episodes.append(int(block.values["episode"][t]))
            steps.append(int(block.values["step"][t]))
            scores.append(float(score[t]) if score is not None else np.nan)
            hashes.append(hashlib.blake2b(block.frames[views[0]][t].tobytes(), digest_size=12).digest())
    return StepIndex(refs, np.asarray(episodes, np.int64), np.asarray(steps, np.int64),
                     np.asarray(scores, np.float32), hashes)


def _within(groups: list[tuple]) -> int:
    """Unordered pairs of the items whose keys are ``groups`` that differ in every key part that counts."""
    from collections import Counter

    def c2(n: int) -> int:
        return n * (n - 1) // 2

    n = len(groups)
    same_hash = sum(c2(k) for k in Counter(g[1] for g in groups).values())
    if groups and groups[0][0] is None:  # pairs within an episode allowed
        return c2(n) - same_hash
    same_episode = sum(c2(k) for k in Counter(g[0] for g in groups).values())
    same_both = sum(c2(k) for k in Counter(groups).values())
    return c2(n) - same_episode - same_hash + same_both


def _between(a: list[tuple], b: list[tuple]) -> int:
    """Pairs (one of ``a``, one of ``b``, disjoint) that differ in every key part that counts."""
    from collections import Counter

    def dot(x: Counter, y: Counter) -> int:
        return sum(n * y[k] for k, n in x.items())

    same_hash = dot(Counter(g[1] for g in a), Counter(g[1] for g in b))
    if a and a[0][0] is None:
        return len(a) * len(b) - same_hash
    same_episode = dot(Counter(g[0] for g in a), Counter(g[0] for g in b))
    return len(a) * len(b) - same_episode - same_hash + dot(Counter(a), Counter(b))


def count_pairs(index: StepIndex, *, contrastive: float = 0.0, threshold: float = 0.0,
                same_episode: bool = False) -> int:
    """How many distinct pairs :func:`sample_pairs` can draw with these settings (counted, not drawn)."""
    keys = [(None if same_episode else int(e), h) for e, h in zip(index.episodes, index.frame_hashes)]
    if contrastive >= 1.0:  # every pair straddles the threshold
        high = index.oracle_scores > threshold
        return _between([k for k, up in zip(keys, high) if up], [k for k, up in zip(keys, high) if not up])
    return _within(keys)


def sample_pairs(index: StepIndex, num_pairs: int, seed: int = 0, *, contrastive: float = 0.0,
                 threshold: float = 0.0, same_episode: bool = False) -> list[PairRef]:
    """Draw up to ``num_pairs`` distinct pairs; fewer when the data has no more distinct pairs.

    ``contrastive`` is the share of pairs drawn as (oracle_score > threshold, <= threshold)
    (privileged, see the module docstring); the rest are uniform over steps.
    """
    if len(index) < 2:
        raise SenseiError(f"only {len(index)} steps with annotation frames: collect more data "
                          "(or lower replay.frame_every) before annotating")
    if not 0.0 <= contrastive <= 1.0:
        raise SenseiError(f"--contrastive is a share of pairs in [0, 1], got {contrastive}")
    high = low = None
    if contrastive > 0:
        if np.isnan(index.oracle_scores).all():
            raise SenseiError("contrastive sampling needs oracle_score in the replay chunks")
        high = np.flatnonzero(index.oracle_scores > threshold)
        low = np.flatnonzero(index.oracle_scores <= threshold)
        if len(high) == 0 or len(low) == 0:
            raise SenseiError(f"contrastive sampling: {len(high)} steps score above {threshold} and "
                              f"{len(low)} at or below it; choose --contrastive-threshold between "
                              f"{np.nanmin(index.oracle_scores):.3g} and {np.nanmax(index.oracle_scores):.3g}")
    rng = np.random.default_rng(seed)
    seen: set[tuple[int, int]] = set()
    pairs: list[PairRef] = []
    # Never more than exist (a huge request would otherwise spin through 50 attempts per missing pair).
    num_pairs = min(num_pairs, count_pairs(index, contrastive=contrastive, threshold=threshold,
                                           same_episode=same_episode))
    attempts_left = 50 * num_pairs + 1000
    while len(pairs) < num_pairs and attempts_left > 0:
        attempts_left -= 1
        if high is not None and rng.random() < contrastive:
            i, j = int(rng.choice(high)), int(rng.choice(low))
            if rng.random() < 0.5:  # the interesting step must not always be a
                i, j = j, i
        else:
            i, j = (int(k) for k in rng.integers(len(index), size=2))
        swapped = bool(rng.random() < 0.5)
        key = (min(i, j), max(i, j))
        if (i == j or key in seen or index.frame_hashes[i] == index.frame_hashes[j]
                or (not same_episode and index.episodes[i] == index.episodes[j])):
            continue
        seen.add(key)
        pairs.append(PairRef(index.refs[i], index.refs[j], int(index.episodes[i]), int(index.steps[i]),
                             int(index.episodes[j]), int(index.steps[j]), swapped))
    return pairs

