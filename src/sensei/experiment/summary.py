"""A trial's small summary: the numbers and curves a report reads, without checkpoints or replay.

``sensei experiment SPEC --summaries DIR`` gives every finished trial a folder ``DIR/<trial>/`` holding its
``config.yaml``, ``episodes.jsonl`` and ``metrics.jsonl`` as the run wrote them (a few tens of KB) and a
``summary.json`` of what needs the replay or a reward model to compute, so that the results of long
experiments can be committed as each run finishes and the report rebuilt from these folders alone (they
read like run folders). ``summary.json`` holds:

* ``counters``: env steps, updates and episodes the run's checkpoint holds; ``episodes``, ``evals``: how many;
* ``rates``: per interaction, events and episodes with the event per 1000 env steps;
* ``r_psi``: R_psi's mean and std per step over the frames the run visited, scored with the given
  reward model (raw, and in units of its training-set std about its mean), when a model is given;
* ``coverage``: distinct map cells the agent stood on (envs whose oracle records positions);
* ``oracle``: each privileged oracle feature (``oracle/*``, ``oracle_score``; positions left out) as its mean
  over the visited steps, and per quarter of the run: where the run spent its time (holding the key, the
  target in view, ...);
* ``train``: every ``train/*`` metric averaged over the run's second half (explore share, entropies, ...).
* ``clock_s``: the run's clock time, summed over its logged intervals (env steps / fps each; the time a
  killed run spent past its last checkpoint, redone on resume, is counted once), and per update.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from sensei import paths
from sensei.config import read_config
from sensei.data import reader
from sensei.report.replay_io import checkpoint_summary, counted_chunk_names
from sensei.utils import read_jsonl

FORMAT = "sensei.run-summary/2"  # 2: the oracle features
SCORE_BATCH = 512  # frames scored by R_psi at once
QUARTERS = 4  # the oracle features' means per quarter of a run (by replay chunks), besides the whole run's
POSITION_KEYS = ("oracle/agent_x", "oracle/agent_y")  # coverage, not features a mean says anything of


def run_summary(run_dir: str | os.PathLike, motif_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """The summary of one run folder (module docstring); ``motif_dir``: the R_psi whose mean over the
    visited frames is reported (e.g. the experiment seed's, for every method of that seed)."""
    run_dir = Path(run_dir)
    cfg = read_config(run_dir / paths.CONFIG_FILE)
    counters = (checkpoint_summary(run_dir) or {}).get("counters") or {}
    steps = int(counters.get("env_steps", 0))
    episodes = [r for r in read_jsonl(run_dir / paths.EPISODES_FILE) if r.get("env_steps", 0) <= steps or not steps]
    metrics = read_jsonl(run_dir / paths.METRICS_FILE)
    evals = [r for r in metrics if "eval/return" in r]
    summary: dict[str, Any] = {
        "format": FORMAT, "run": run_dir.name, "env": cfg.env.id, "behavior": cfg.behavior.name,
        "variant": cfg.behavior.variant, "seed": cfg.run.seed, "counters": counters,
        "episodes": len(episodes), "evals": len(evals), "rates": interaction_rates(episodes, steps),
        "train": second_half_means(metrics), "clock_s": clock_seconds(metrics),
    }
    visited = _visited(run_dir, motif_dir)
    summary["coverage"], summary["oracle"] = visited["coverage"], visited["oracle"]
    if motif_dir is not None:
        summary["r_psi"] = visited["r_psi"]
    return summary


def interaction_rates(episodes: list[dict[str, Any]], steps: int) -> dict[str, dict[str, float]]:
    """Per interaction: events and episodes with at least one event, per 1000 env steps."""
    names = sorted({k.split("/", 1)[1] for r in episodes for k in r if k.startswith("interactions/")})
    per = 1000.0 / steps if steps else float("nan")
    return {name: {"events_per_1k": per * sum(r.get(f"interactions/{name}", 0) for r in episodes),
                   "episodes_per_1k": per * sum(1 for r in episodes if r.get(f"interactions/{name}", 0) > 0)}
            for name in names}


def clock_seconds(metrics: list[dict[str, Any]]) -> dict[str, float | None]:
    """The run's clock seconds from its metrics records (each covers the env steps since the one before at
    its ``fps``), in all and per update; None without speed records."""
    total, last = 0.0, 0
    for r in metrics:
        if "fps" not in r:
            continue
        steps = r["env_steps"] - last
        if steps > 0 and r["fps"] > 0:
            total += steps / r["fps"]  # every interval counted adds a positive time
        last = r["env_steps"]
    updates = max((r.get("updates", 0) for r in metrics), default=0)
    if not total:
        return {"total": None, "per_update": None}
    return {"total": total, "per_update": total / updates if updates else None}


def second_half_means(metrics: list[dict[str, Any]]) -> dict[str, float]:
    """Every ``train/*`` metric averaged over the records of the run's second half (by env steps)."""
    records = [r for r in metrics if any(k.startswith("train/") for k in r)]
    if not records:
        return {}
    half = records[-1]["env_steps"] / 2
    late = [r for r in records if r["env_steps"] > half] or records[-1:]
    keys = sorted({k for r in late for k in r if k.startswith("train/")})
    return {k: float(np.mean([r[k] for r in late if k in r])) for k in keys}


def _visited(run_dir: Path, motif_dir: str | os.PathLike | None) -> dict[str, Any]:
    """Coverage (distinct cells), the oracle features' means (whole run and per quarter) and, with a reward
    model, R_psi's mean over the frames of the counted chunks."""
    model = None
    if motif_dir is not None:
        from sensei.motif.model import load_reward_model  # torch: only when scoring

        model = load_reward_model(motif_dir, device="cpu")
        view = model.metadata.get("train_view", "main")
    cells: set[tuple[float, float]] = set()
    total, total_sq, count = 0.0, 0.0, 0
    names = counted_chunk_names(run_dir)
    sums: dict[str, np.ndarray] = {}  # per oracle feature: its sum over each quarter's chunks
    steps = np.zeros(QUARTERS)
    for k, name in enumerate(names):
        keys = ("oracle/", "oracle_score", "vector")
        block = reader.read_chunk(run_dir, name, keys=keys, views=(view,) if model is not None else ())
        if "oracle/agent_x" in block.values:
            cells.update(zip(block.values["oracle/agent_x"].tolist(), block.values["oracle/agent_y"].tolist()))
        quarter = k * QUARTERS // len(names)
        features = {key: v for key, v in block.values.items() if key.startswith("oracle") and key not in POSITION_KEYS}
        for key, values in features.items():
            sums.setdefault(key, np.zeros(QUARTERS))[quarter] += float(np.sum(values))
        if features:
            steps[quarter] += len(next(iter(features.values())))
        if model is None:
            continue
        kept = block.kept(view)
        frames = [f for f in block.frames[view] if f is not None]
        if not frames:
            continue
        vector = block.values["vector"][kept] if "vector" in block.values else None
        for start in range(0, len(frames), SCORE_BATCH):
            part = np.stack(frames[start:start + SCORE_BATCH])
            vec = None if vector is None else vector[start:start + SCORE_BATCH]
            scores = model.score(part, vec, normalize=False).astype(np.float64)
            total, total_sq, count = total + scores.sum(), total_sq + (scores ** 2).sum(), count + len(scores)
    out: dict[str, Any] = {"coverage": len(cells) if cells else None, "oracle": {
        key: {"mean": float(total_q.sum() / steps.sum()),
              "quarters": [float(v / n) if n else None for v, n in zip(total_q, steps)]}
        for key, total_q in sorted(sums.items())} if steps.sum() else {}}
    if model is not None:
        mean = total / count if count else float("nan")
        std = float(np.sqrt(max(total_sq / count - mean ** 2, 0.0))) if count else float("nan")
        out["r_psi"] = {"mean": mean, "std": std, "frames": count,
                        "mean_standardized": float(model.stats.standardize(mean))}
    return out


#: The files of a run folder a summary folder copies (what the experiment report reads).
COPIED = (paths.CONFIG_FILE, paths.EPISODES_FILE, paths.METRICS_FILE)
SUMMARY_FILE = "summary.json"
