"""The report's tables from the trials' logs and summaries: the reward balance, per-seed explore shares and
policy entropies (the switches side by side), the summaries' R_psi, coverage and rates, and where the runs
spent their time (oracle features). Each returns markdown lines, empty when nothing it reads was logged."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sensei import paths
from sensei.experiment.stats import fmt, interval
from sensei.experiment.summary import SUMMARY_FILE, second_half_means
from sensei.utils import read_jsonl

BALANCE_PREFIX = "train/expl/"
BALANCE_KEYS = ("adv_share/", "return_scale/", "reward/", "sensei/explore_fraction")


def balance(run_dir: Path) -> dict[str, float]:
    """A run's reward balance over the second half of exploration (by env steps, as in its summary): the
    mean of each logged ``train/expl/`` source metric that says whether a term acts (issue 10's "visible
    balance")."""
    late = second_half_means(read_jsonl(run_dir / paths.METRICS_FILE))
    return {k[len(BALANCE_PREFIX):]: v for k, v in late.items()
            if k.startswith(BALANCE_PREFIX) and k[len(BALANCE_PREFIX):].startswith(BALANCE_KEYS)}


def balance_table(runs: dict[str, list[Path]]) -> list[str]:
    """Markdown lines: per method, the mean over seeds of :func:`balance`; empty when nothing was logged."""
    per_method = {m: [balance(d) for d in dirs if (d / paths.METRICS_FILE).exists()] for m, dirs in runs.items()}
    per_method = {m: rows for m, rows in per_method.items() if any(rows)}  # random logs no sources
    keys = sorted({k for rows in per_method.values() for row in rows for k in row})
    if not keys:
        return []
    lines = ["Reward balance over the second half of exploration (mean over seeds of each run's mean): "
             "`adv_share/<src>` is a source's share of |weight x normalised advantage|, `return_scale/<src>` "
             "its S (1 = clamped), `reward/<src>` its raw imagined reward, `sensei/explore_fraction` the share "
             "of imagined steps in explore mode.", "",
             "| method | " + " | ".join(f"`{k}`" for k in keys) + " |", "|---|" + "---|" * len(keys)]
    for method, rows in per_method.items():
        cells = [f"{np.mean(vals):.3g}" if (vals := [r[k] for r in rows if k in r]) else "–" for k in keys]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return lines + [""]


SEED_COLUMNS = {"sensei/explore_fraction": "share of imagined steps in explore mode",
                "entropy": "policy entropy (nats)"}


def _seed(run_dir: Path) -> str:
    """The seed in a trial folder's name (``<method>-s<seed>``)."""
    return Path(run_dir).name.rsplit("-s", 1)[-1]


def per_seed_table(runs: dict[str, list[Path]], key: str) -> list[str]:
    """Markdown lines: one row per seed, one column per method that logged ``train/expl/<key>``, each cell the
    mean over the run's second half; a last row with the mean [interval] over seeds. Empty when no method
    logged it (the per-seed explore shares of the switches side by side, and the policies' entropies)."""
    cells: dict[str, dict[str, float]] = {}
    for method, dirs in runs.items():
        for d in dirs:
            late = second_half_means(read_jsonl(Path(d) / paths.METRICS_FILE))
            if BALANCE_PREFIX + key in late:
                cells.setdefault(method, {})[_seed(d)] = late[BALANCE_PREFIX + key]
    if not cells:
        return []
    seeds = sorted({s for column in cells.values() for s in column}, key=lambda s: (len(s), s))
    lines = [f"Per seed, over the second half of exploration: `{key}`, the {SEED_COLUMNS.get(key, key)}.", "",
             "| seed | " + " | ".join(cells) + " |", "|---|" + "---|" * len(cells)]
    for seed in seeds:
        row = [f"{cells[m][seed]:.3g}" if seed in cells[m] else "–" for m in cells]
        lines.append(f"| {seed} | " + " | ".join(row) + " |")
    means = [fmt(*interval(np.array(list(cells[m].values()))), spec=".3g") for m in cells]
    lines.append("| mean | " + " | ".join(means) + " |")
    return lines + [""]


def semantic_table(runs: dict[str, list[Path]]) -> list[str]:
    """Markdown lines from the runs' summary.json (when they have one): mean R_psi per step of the visited frames
    (standardised by each seed's R_psi), coverage and episodes with each interaction per 1000 steps, as mean
    [interval] over seeds; empty when no run has a summary."""
    loaded = {m: [json.loads((d / SUMMARY_FILE).read_text()) for d in dirs if (d / SUMMARY_FILE).exists()]
              for m, dirs in runs.items()}
    loaded = {m: rows for m, rows in loaded.items() if rows}
    if not loaded:
        return []
    names = sorted({n for rows in loaded.values() for r in rows for n in r.get("rates", {})})
    header = ["R_psi per step (std units)", "cells visited", *(f"episodes with {n} /1k steps" for n in names)]
    lines = ["Per trial summaries (`sensei experiment SPEC --summaries`): R_psi of the frames each run visited, scored "
             "with its seed's R_psi in units of that R_psi's training-set std about its mean; distinct cells the "
             "agent stood on; episodes with each interaction per 1000 env steps. Mean [interval] over seeds.", "",
             "| method | seeds | " + " | ".join(header) + " |", "|---|---|" + "---|" * len(header)]
    for method, rows in loaded.items():
        columns = [[r["r_psi"]["mean_standardized"] for r in rows if r.get("r_psi")],
                   [r["coverage"] for r in rows if r.get("coverage") is not None],
                   *([r["rates"].get(n, {}).get("episodes_per_1k", 0.0) for r in rows] for n in names)]
        cells = [fmt(*interval(np.array(c, float)), spec=".3g") if c else "–" for c in columns]
        lines.append(f"| {method} | {len(rows)} | " + " | ".join(cells) + " |")
    return lines + [""]


def oracle_table(runs: dict[str, list[Path]]) -> list[str]:
    """Markdown lines from the runs' summary.json: where each method spent its time, as each privileged oracle
    feature's mean over the visited steps (whole run, and its last quarter), mean [interval] over seeds; one
    row per feature, one column per method. Empty without summaries that hold oracle features."""
    loaded = {m: [json.loads((d / SUMMARY_FILE).read_text()) for d in dirs if (d / SUMMARY_FILE).exists()]
              for m, dirs in runs.items()}
    loaded = {m: [r["oracle"] for r in rows if r.get("oracle")] for m, rows in loaded.items()}
    loaded = {m: rows for m, rows in loaded.items() if rows}
    if not loaded:
        return []
    features = sorted({f for rows in loaded.values() for r in rows for f in r})
    lines = ["Where the runs spent their time (summaries): each oracle feature's mean over the steps a run visited, "
             "over the whole run / its last quarter; mean [interval] over seeds.", "",
             "| feature | " + " | ".join(loaded) + " |", "|---|" + "---|" * len(loaded)]
    for feature in features:
        cells = []
        for rows in loaded.values():
            whole = [r[feature]["mean"] for r in rows if feature in r]
            last = [r[feature]["quarters"][-1] for r in rows if feature in r and r[feature]["quarters"][-1] is not None]
            parts = (fmt(*interval(np.array(v, float)), spec=".3g") if v else "–" for v in (whole, last))
            cells.append(" / ".join(parts))
        lines.append(f"| `{feature}` | " + " | ".join(cells) + " |")
    return lines + [""]
