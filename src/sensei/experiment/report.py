"""Aggregation of an experiment: interaction counts and returns across seeds, with honest intervals.

Per env and variant, from the trials' ``episodes.jsonl``:

* interaction counts over exploration steps (cumulative), mean and standard-error band
  across seeds (the paper's interaction figure);
* final counts: mean and a 95% percentile-bootstrap interval over seeds (``rliable``) where
  there are >= 3 seeds, else mean ± standard error; the probability that the first method
  beats each other one (``rliable``'s probability of improvement) with its interval;
* task return per episode during exploration (mean ± s.e.);
* from the trials' ``metrics.jsonl``: the reward balance per method and, per seed, the switch's explore
  share and the policy entropy over the second half of exploration (the switches side by side);
* downstream finetuning curves (return and success) from each explored world model vs DreamerV3 from
  scratch, smoothed over 3 bins as the paper does (mean ± s.e.), and the last episodes' numbers.

Everything lands in ``OUT/report/``: ``report.md`` and one PNG per figure.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np

from sensei import paths
from sensei.experiment.stats import MIN_SEEDS_FOR_CI, fmt, interval, probability_of_improvement
from sensei.experiment.tables import SEED_COLUMNS, balance_table, oracle_table, per_seed_table, semantic_table
from sensei.report.plots import binned, interaction_totals, pyplot, save_figure
from sensei.utils import atomic_write_text, read_jsonl

SMOOTH = 3  # the paper smooths finetuning curves with a window of 3


def _se(values: np.ndarray, axis: int = 0) -> np.ndarray:
    n = np.sum(np.isfinite(values), axis=axis)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.where(n > 1, np.nanstd(values, axis=axis, ddof=1) / np.sqrt(np.maximum(n, 1)), 0.0)


def _nanmean(values: np.ndarray, axis: int = 0) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(values, axis=axis)


def cumulative_counts(run_dir: Path, name: str, grid: np.ndarray) -> np.ndarray:
    """Interaction ``name`` summed over the episodes finished by each step of ``grid``."""
    records = read_jsonl(Path(run_dir) / paths.EPISODES_FILE)
    steps = np.array([r["env_steps"] for r in records], float)
    counts = np.array([r.get(f"interactions/{name}", 0) for r in records], float)
    return np.array([counts[steps <= g].sum() for g in grid])


def smooth(curve: np.ndarray, window: int = SMOOTH) -> np.ndarray:
    """Centred moving average over the finite entries (edges use the entries available)."""
    out = np.full(len(curve), np.nan)
    half = window // 2
    for i in range(len(curve)):
        part = curve[max(0, i - half): i + half + 1]
        if np.isfinite(part).any():
            out[i] = np.nanmean(part)
    return out


def _grid(runs: dict[str, list[Path]], bins: int = 20) -> np.ndarray:
    last = max((r["env_steps"] for dirs in runs.values() for d in dirs
                for r in read_jsonl(Path(d) / paths.EPISODES_FILE)), default=1)
    return np.linspace(last / bins, last, bins)


def _band(ax, grid, curves: np.ndarray, label: str, style: str) -> None:
    mean, se = _nanmean(curves, 0), _se(curves, 0)
    ax.plot(grid, mean, style, linewidth=2, label=label)
    ax.fill_between(grid, mean - se, mean + se, alpha=0.2)


_STYLES = ("-", "--", ":", "-.")


def plot_interaction_curves(runs: dict[str, list[Path]], names: list[str], out: Path, title: str) -> Path:
    """One panel per interaction: cumulative count over env steps, mean ± s.e. across seeds."""
    plt = pyplot()
    grid = _grid(runs)
    cols = min(3, len(names))
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(max(7.0, 4.2 * cols), 3.2 * rows + 0.4), squeeze=False)
    for ax, name in zip(axes.flat, names):
        for k, (method, dirs) in enumerate(runs.items()):
            _band(ax, grid, np.array([cumulative_counts(d, name, grid) for d in dirs]),
                  f"{method} (n={len(dirs)})", _STYLES[k % len(_STYLES)])
        ax.set_title(name)
        ax.set_xlabel("exploration env steps")
        ax.set_ylabel("cumulative count")
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(title)
    return save_figure(fig, out)


def plot_final_counts(finals: dict[str, dict[str, tuple]], names: list[str], out: Path, title: str) -> Path:
    """Grouped bars of final counts per method with their interval (CI95 or ± s.e.) as error bars."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(max(6.0, 1.2 * len(names) * max(1, len(finals)) / 2 + 2), 4))
    width = 0.8 / max(1, len(finals))
    x = np.arange(len(names))
    for k, (method, per_name) in enumerate(finals.items()):
        mean = np.array([per_name[n][0] for n in names])
        low = np.array([per_name[n][1] for n in names])
        high = np.array([per_name[n][2] for n in names])
        ax.bar(x + (k - (len(finals) - 1) / 2) * width, mean, width,
               yerr=np.stack([mean - low, high - mean]), capsize=3, label=method)
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=30, ha="right")
    ax.set_ylabel("count over the whole run")
    ax.set_title(title)
    ax.legend(fontsize=8)
    return save_figure(fig, out)


def plot_return_curves(runs: dict[str, list[Path]], out: Path, title: str, smoothing: int = 1,
                       key: str = "return", ylabel: str = "episode return") -> Path:
    """Episode ``key`` (the return; ``terminated`` gives the success rate) over env steps, mean ± s.e.
    across seeds (optionally smoothed per seed)."""
    plt = pyplot()
    grid = _grid(runs)
    fig, ax = plt.subplots(figsize=(7, 4))
    for k, (method, dirs) in enumerate(runs.items()):
        curves = np.array([smooth(binned(d, key, grid), smoothing) if smoothing > 1
                           else binned(d, key, grid) for d in dirs])
        _band(ax, grid, curves, f"{method} (n={len(dirs)})", _STYLES[k % len(_STYLES)])
    ax.set_xlabel("env steps")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    return save_figure(fig, out)


WARNING_PREFIX = "sensei: warning: "


def trial_warnings(folders) -> list[str]:
    """The warnings a trial's steps printed (``sensei: warning: ...`` lines of their
    ``experiment-*.log``, e.g. SENSEI's switch staying in one mode), each once, in order."""
    seen: dict[str, None] = {}
    for folder in folders:
        for log in sorted(Path(folder).glob("experiment-*.log")):
            for line in log.read_text(errors="replace").splitlines():
                if line.startswith(WARNING_PREFIX):
                    seen.setdefault(line[len(WARNING_PREFIX):].strip(), None)
    return list(seen)


def warning_lines(summary: dict[str, Any]) -> list[str]:
    """Markdown lines listing each trial's warnings; empty when none printed any."""
    rows = [(r["id"], w) for r in summary["tasks"] for w in r.get("warnings") or []]
    if not rows:
        return []
    return ["## Warnings from the trials", "", *(f"- `{trial}`: {text}" for trial, text in rows), ""]


LAST_EPISODES = 5  # the finetuning table's "end of the run": its last 5 episodes, as the paper's final numbers


def finetune_section(ft: dict[str, list[Path]], report_dir: Path, env: str, variant: str, tag: str) -> list[str]:
    """Markdown lines and two PNGs for the downstream runs of one env: return and success (episodes that
    ended by the task, not the time limit: on the key envs and MiniGrid the task solved) per start."""
    ft_png = plot_return_curves(ft, report_dir / f"finetune_{tag}.png",
                                f"Finetuning: {env} ({variant}), smoothed over {SMOOTH} bins", smoothing=SMOOTH)
    success_png = plot_return_curves(ft, report_dir / f"finetune_success_{tag}.png",
                                     f"Finetuning success: {env} ({variant}), smoothed over {SMOOTH} bins",
                                     smoothing=SMOOTH, key="terminated", ylabel="episodes ended by the task")
    episodes = {m: [read_jsonl(d / paths.EPISODES_FILE) for d in dirs] for m, dirs in ft.items()}
    lines = ["### Downstream finetuning from each explored world model vs from scratch", "",
             f"Mean [interval] over seeds of each run's last {LAST_EPISODES} episodes; success: the share of "
             "them that ended by the task (terminated, not truncated by the time limit); all: successes over "
             "every episode of the seeds' runs.", "",
             f"| start | seeds | return, last {LAST_EPISODES} episodes | success, last {LAST_EPISODES} | "
             "success, all episodes |", "|---|---|---|---|---|"]
    for method, runs in episodes.items():
        ret = interval(np.array([np.mean([r["return"] for r in rs][-LAST_EPISODES:] or [0.0]) for rs in runs]))
        won = interval(np.array([np.mean([bool(r.get("terminated")) for r in rs][-LAST_EPISODES:] or [False])
                                 for rs in runs]))
        total = sum(bool(r.get("terminated")) for rs in runs for r in rs)
        lines.append(f"| {method} | {len(runs)} | {fmt(*ret)} | {fmt(*won, spec='.2f')} | "
                     f"{total} of {sum(len(rs) for rs in runs)} |")
    return lines + ["", f"![finetuning]({ft_png.name})", "", f"![finetuning success]({success_png.name})", ""]


def _groups(summary: dict[str, Any], kind: str) -> dict[tuple[str, str], dict[str, list[Path]]]:
    groups: dict[tuple[str, str], dict[str, list[Path]]] = {}
    for row in summary["tasks"]:
        if row["kind"] == kind and row["status"] != "pending" and (Path(row["run_dir"]) / paths.EPISODES_FILE).exists():
            groups.setdefault((row["env"], row["variant"]), {}).setdefault(row["method"], []).append(
                Path(row["run_dir"]))
    return groups


def write_experiment_report(summary: dict[str, Any], out: Path) -> Path:
    """Write ``out/report/report.md`` and its PNGs from a run summary; returns the report's path."""
    from sensei.experiment.tasks import env_slug

    report_dir = Path(out) / paths.REPORT_DIR
    report_dir.mkdir(parents=True, exist_ok=True)
    counts = summary["counts"]
    lines = ["# sensei experiment report", "",
             f"Trials: {counts['done']} done, {counts['failed']} failed, {counts['blocked']} blocked"
             + (f", {counts['pending']} not finished yet (left out below)." if counts.get("pending") else "."), ""]
    problems = [r for r in summary["tasks"] if r["status"] in ("failed", "blocked")]
    if problems:
        lines += ["| trial | status | error |", "|---|---|---|"]
        lines += [f"| {r['id']} | {r['status']} | {r['error'] or ''} |" for r in problems]
        lines.append("")
    lines += warning_lines(summary)
    finetune = _groups(summary, "finetune")
    for (env, variant), runs in _groups(summary, "explore").items():
        tag = f"{env_slug(env)}_{variant}"
        seeds = {m: len(d) for m, d in runs.items()}
        lines += [f"## {env} ({variant})", ""]
        totals = {m: [interaction_totals(d) for d in dirs] for m, dirs in runs.items()}
        names = sorted({n for ts in totals.values() for t in ts for n in t})
        finals = {m: {n: interval(np.array([t.get(n, 0) for t in ts], float)) for n in names}
                  for m, ts in totals.items()}
        returns = {m: interval(np.array([np.mean([r["return"] for r in read_jsonl(d / paths.EPISODES_FILE)] or [0.0])
                                         for d in dirs])) for m, dirs in runs.items()}
        lines += ["Final interaction counts (summed over a run's episodes) and mean episode return during "
                  f"exploration: mean [95% bootstrap CI over seeds] with >= {MIN_SEEDS_FOR_CI} seeds, "
                  "else mean ± standard error.", ""]
        lines += ["| method | seeds | " + " | ".join(names) + " | return |", "|---|---|" + "---|" * (len(names) + 1)]
        for method in runs:
            cells = [fmt(*finals[method][n]) for n in names]
            lines.append(f"| {method} | {seeds[method]} | " + " | ".join(cells) + f" | {fmt(*returns[method])} |")
        lines.append("")
        first = next(iter(runs))
        others = [m for m in runs if m != first and min(seeds[m], seeds[first]) >= MIN_SEEDS_FOR_CI]
        if others and names:
            lines += [f"Probability that {first} has the higher final count (P(X > Y), 95% bootstrap CI):", "",
                      "| vs | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
            for other in others:
                cells = []
                for n in names:
                    x = [t.get(n, 0) for t in totals[first]]
                    y = [t.get(n, 0) for t in totals[other]]
                    p, lo, hi = probability_of_improvement(np.array(x), np.array(y))
                    cells.append(f"{p:.2f} [{lo:.2f}, {hi:.2f}]")
                lines.append(f"| {other} | " + " | ".join(cells) + " |")
            lines.append("")
        lines += balance_table(runs)
        for key in SEED_COLUMNS:
            lines += per_seed_table(runs, key)
        lines += semantic_table(runs)
        lines += oracle_table(runs)
        shown = [n for n in names if any(finals[m][n][0] > 0 for m in runs)] or names[:3]
        if shown:
            curves = plot_interaction_curves(runs, shown, report_dir / f"interactions_{tag}.png",
                                             f"Interactions during exploration: {env} ({variant})")
            bars = plot_final_counts({m: finals[m] for m in runs}, shown, report_dir / f"final_counts_{tag}.png",
                                     f"Final interaction counts: {env} ({variant})")
            lines += [f"![interactions over steps]({curves.name})", "", f"![final counts]({bars.name})", ""]
        task_png = plot_return_curves(runs, report_dir / f"task_return_{tag}.png",
                                      f"Task return during exploration: {env} ({variant})")
        lines += [f"![task return]({task_png.name})", ""]
        if (env, variant) in finetune:
            lines += finetune_section(finetune[(env, variant)], report_dir, env, variant, tag)
    report = report_dir / paths.REPORT_FILE
    atomic_write_text(report, "\n".join(lines) + "\n")
    return report
