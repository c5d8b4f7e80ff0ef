"""One annotation call from settings (:class:`sensei.config.AnnotateConfig`): run, dry-run or report a job.

The CLI (``sensei annotate``), the Python API (``sensei.annotate``) and the pipeline all come here.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

from sensei import guard, paths
from sensei.config import AnnotateConfig
from sensei.data.reader import read_steps
from sensei.errors import ConfigError, SenseiError, redact
from sensei.labeling.annotators import Annotator, Annotators, OracleAnnotator, parse_models
from sensei.labeling.job import (
    JobProgress,
    JobSettings,
    env_id_of,
    open_job,
    plan_pairs,
    run_job,
)
from sensei.labeling.local import TransformersAnnotator
from sensei.labeling.pricing import estimate, load_prices
from sensei.labeling.prompts import PromptTemplate, default_prompt, load_prompt
from sensei.labeling.replies import one_line
from sensei.labeling.store import LabelStore
from sensei.progress import ProgressBar
from sensei.results import AnnotateResult
from sensei.rundir import label_store_path, label_store_paths


def job_settings(cfg: AnnotateConfig) -> JobSettings:
    """The job's pair-sampling and scheduling settings from the config section."""
    views = tuple(cfg.views)
    return JobSettings(job=cfg.job or cfg.annotator, num_pairs=cfg.pairs, seed=cfg.seed, views=views,
                       train_view=cfg.train_view or views[0], contrastive=cfg.contrastive,
                       contrastive_threshold=cfg.contrastive_threshold, same_episode=cfg.same_episode,
                       concurrency=cfg.concurrency, limit=cfg.limit)


def _prompt(cfg: AnnotateConfig, env_id: str) -> PromptTemplate | None:
    return load_prompt(cfg.prompt or default_prompt(env_id)) if cfg.annotator != "oracle" else None


def _max_tokens(cfg: AnnotateConfig, prompt: PromptTemplate | None) -> int:
    return cfg.max_tokens or max(16, 2 * (prompt.expected_completion_tokens if prompt else 0))


#: Env families whose steps carry no privileged state (sensei.envs.gym_generic: oracle_score is always 0).
NO_ORACLE_FAMILIES = ("gym",)


def _check_run(run_dir: Path) -> None:
    if not (run_dir / paths.REPLAY_DIR).exists():
        raise SenseiError(f"{run_dir} has no {paths.REPLAY_DIR}/ folder: pass a run folder written by `sensei collect`")


def _check_oracle(cfg: AnnotateConfig, env_id: str) -> None:
    """The oracle reads privileged state; on an env without it every pair would be a tie, silently."""
    if cfg.annotator == "oracle" and env_id.partition(":")[0] in NO_ORACLE_FAMILIES:
        raise ConfigError(f"--annotator oracle needs an env with privileged state, and {env_id} has none "
                          "(its oracle score is 0 at every step)",
                          fix="label with a VLM instead: --annotator openai --base-url URL --model MODEL")


def view_models(cfg: AnnotateConfig) -> dict[str, str]:
    """The model of each view (the annotator's name for the oracle and local annotators)."""
    views = tuple(cfg.views)
    if cfg.annotator == "openai":
        return parse_models(cfg.model, views)
    if "=" in cfg.model:
        raise ConfigError(f"one model per view (--model {cfg.model}) needs --annotator openai")
    return {view: cfg.annotator for view in views}


def make_annotators(cfg: AnnotateConfig, max_tokens: int) -> Annotators:
    """The annotator the settings name (oracle, an OpenAI-compatible endpoint, or a local transformers
    VLM); one per view when the views have different models."""
    if cfg.annotator == "oracle":
        return OracleAnnotator(margin=cfg.margin)
    if cfg.annotator == "transformers":
        if not cfg.model_path:
            raise ConfigError("--annotator transformers needs --model-path FOLDER (a saved transformers VLM)")
        return TransformersAnnotator(cfg.model_path, device=cfg.device, max_new_tokens=max_tokens,
                                     temperature=cfg.temperature)
    from sensei.labeling.openai_annotator import OpenAIAnnotator

    prices = load_prices(cfg.prices)
    models = view_models(cfg)
    by_model: dict[str, Annotator] = {}
    for model in dict.fromkeys(models.values()):
        by_model[model] = OpenAIAnnotator(
            model, base_url=cfg.base_url, api_key_env=cfg.api_key_env, temperature=cfg.temperature,
            detail=cfg.detail, max_tokens=max_tokens, timeout=cfg.timeout, retries=cfg.retries,
            rate_limit=cfg.rate_limit, max_connections=cfg.concurrency, prices=prices,
            image_format=cfg.image_format, jpeg_quality=cfg.jpeg_quality)
    if len(by_model) == 1:
        return next(iter(by_model.values()))
    return {view: by_model[model] for view, model in models.items()}


def run_annotation(run_dir: Path, cfg: AnnotateConfig, env_id: str | None = None, log=print,
                   reask_unparseable: bool = False) -> AnnotateResult:
    """Label the job's pending pairs (creating or extending the job first); returns an AnnotateResult.

    ``reask_unparseable`` first puts the pairs that ended invalid through an unparseable reply back to
    pending (only their unparseable views are asked, and paid for, again). A job that fails before
    anything was answered leaves no label store behind.
    """
    _check_run(run_dir)
    settings = job_settings(cfg)
    env_id = env_id or env_id_of(run_dir)
    _check_oracle(cfg, env_id)
    prompt = _prompt(cfg, env_id)
    view_models(cfg)  # a per-view model list that does not fit the views fails before any work
    annotator = make_annotators(cfg, _max_tokens(cfg, prompt))
    store_path = label_store_path(run_dir, settings.job)
    folder, new_job = store_path.parent, not store_path.exists()
    empty = False
    try:
        # One process per job (two would pay for the same pairs twice); SIGTERM commits what was answered.
        with guard.hold(folder, "annotation job"), guard.sigterm_as_interrupt():
            store, added = open_job(run_dir, settings, annotator, prompt, env_id, store_path)
            failed = True
            try:
                if reask_unparseable:
                    log(f"job {settings.job}: {store.reopen_unparseable()} pairs with an unparseable reply to "
                        "ask again")
                counts = store.counts()
                total = sum(counts.values())
                log(f"job {settings.job}: {total} pairs ({added} new, {counts['pending']} to label) -> {store.path}")
                if total < cfg.pairs:
                    log(f"note: the replay holds only {total} distinct pairs for these settings")
                result = _run_with_progress(run_dir, store, annotator, prompt, settings, counts, cfg.progress)
                counts = store.counts()
                failed = result.failed > 0
            finally:
                empty = failed and new_job and not store.holds_answers()
                store.close()
                if empty:  # nothing paid for is lost, and distill finds no store in the way
                    _remove_store(store.path)
    finally:
        if empty and folder.is_dir() and not any(p.name != paths.LOCK_FILE for p in folder.iterdir()):
            shutil.rmtree(folder, ignore_errors=True)
    log(f"done {counts['done']}, invalid {counts['invalid']}, pending {counts['pending']}; "
        f"{result.sent} requests sent, {result.failed} failed; spent ${result.spent:.4f}")
    if result.failed:
        log(redact(f"last failure: {result.last_error}"))
    if empty:
        log(f"no request was answered: the job's label store was removed ({store.path})")
    elif counts["pending"]:
        log("re-run the same command to label the pending pairs")
    return AnnotateResult(Path(store.path), counts["done"], counts["invalid"], counts["pending"],
                          result.sent, result.failed, result.spent)


def _run_with_progress(run_dir: Path, store: LabelStore, annotator: Annotators, prompt: PromptTemplate | None,
                       settings: JobSettings, counts: dict[str, int], progress: bool) -> JobProgress:
    start, closed_before = time.monotonic(), counts["done"] + counts["invalid"]
    with ProgressBar(sum(counts.values()), "annotate", done=closed_before, enabled=progress and counts["pending"] > 0,
                     fields={"rate": "0.0 pairs/s", "spent": f"${store.spent():.4f}"}) as bar:

        def on_progress(p: JobProgress) -> None:
            rate = (p.closed - closed_before) / max(time.monotonic() - start, 1e-9)
            bar.update(completed=p.closed, rate=f"{rate:.1f} pairs/s", spent=f"${p.spent:.4f}",
                       status=redact(f"retrying: {p.retrying}") if p.retrying else "")

        return run_job(run_dir, store, annotator, prompt, settings, on_progress if bar.enabled else None)


def dry_run(run_dir: Path, cfg: AnnotateConfig, env_id: str | None = None, log=print) -> None:
    """Print the pairs, requests, tokens and cost the job would take; sends nothing."""
    _check_run(run_dir)
    settings = job_settings(cfg)
    prompt = _prompt(cfg, env_id or env_id_of(run_dir))
    max_tokens = _max_tokens(cfg, prompt)
    path = label_store_path(run_dir, settings.job)
    pending_refs: list[str] = []
    context_done = False
    stored: set[tuple[str, str]] = set()
    if path.exists():
        store = LabelStore(path)
        try:
            pending_refs = [p.ref_a for p in store.pending()]
            stored = store.pair_keys()
            context_done = "context" in store.meta()
        finally:
            store.close()
    new = [p for p in plan_pairs(run_dir, settings) if (p.ref_a, p.ref_b) not in stored
           and (p.ref_b, p.ref_a) not in stored] if len(stored) < settings.num_pairs else []
    pairs = len(pending_refs) + len(new)
    sample_ref = (pending_refs + [p.ref_a for p in new] or [None])[0]
    prices = load_prices(cfg.prices)
    frame_size = (224, 224)
    if sample_ref is not None:
        view = settings.views[0]
        frame_size = read_steps(run_dir, [sample_ref], keys=(), views=(view,))[sample_ref].frames[view].shape[:2]
    est = estimate(pairs, view_models(cfg), prompt, prices, cfg.detail, max_tokens, frame_size, context_done)
    log(f"job {settings.job}: {est.pairs} pairs to label, {est.requests} requests ({len(settings.views)} view(s) each)")
    if prompt is None:
        log("oracle annotator: no tokens, no cost")
        return
    log(f"estimated tokens: {est.prompt_tokens:,} prompt + {est.completion_tokens:,} completion "
        f"(prompt {prompt.name}, image detail {cfg.detail})")
    unpriced = [m for m in est.cost_by_model if not prices.known(m)]
    if unpriced:
        log(f"estimated cost: unknown (no price for {', '.join(map(repr, unpriced))}; add one with --prices FILE)")
        return
    several = len(est.cost_by_model) > 1
    rates = ", ".join(f"{m}{f' ${cost:.4f}' if several else ''} at ${prices.lookup(m)[0]}/${prices.lookup(m)[1]}"
                      for m, cost in est.cost_by_model.items())
    log(f"estimated cost: ${est.cost:.4f} ({rates} per 1M tokens in/out)")


def print_report(run_dir: Path, job: str, log=print) -> None:
    """Print a job's labels, position bias, view agreement, requests and cost."""
    path = label_store_path(run_dir, job)
    if not path.exists():
        found = [p.parent.name for p in label_store_paths(run_dir)]
        raise SenseiError(f"no annotation job {job!r} in {run_dir} (jobs: {', '.join(found) or 'none'}); "
                          "pass --job NAME")
    store = LabelStore(path)
    try:
        report = store.report()
    finally:
        store.close()
    meta = report.pop("meta")
    log(f"job {job}: annotator {meta.get('annotator')}, model {meta.get('model')}, prompt {meta.get('prompt')} "
        f"({meta.get('prompt_version')}), views {meta.get('views')}")
    log(f"pairs: {json.dumps(report['pairs'])}; canonical labels of done pairs: {json.dumps(report['labels'])}")
    if report["first_share"] is not None:
        log(f"position bias: first image {report['first_share']:.1%}, second image {report['second_share']:.1%} "
            f"of the 0/1 answers as presented {json.dumps(report['answers_as_presented'])}")
    if report["view_agreement"] is not None:
        log(f"view agreement: {report['view_agreement']:.1%} ({report['disagreeing_pairs']} pairs dropped)")
    context_cost = float(meta.get("context_cost", 0))
    log(f"requests: {report['requests']} ({report['retries']} retries, {report['unparseable']} unparseable, "
        f"{report['failed']} failed); tokens {report['prompt_tokens']:,} prompt + "
        f"{report['completion_tokens']:,} completion; cost ${report['cost'] + context_cost:.4f}")
    if report["unparseable_sample"] is not None:
        log(f"unparseable replies: {report['unparseable']} ({report['unparseable_pairs']} pairs invalid, "
            f"re-ask them with --reask-unparseable), e.g. {one_line(redact(report['unparseable_sample']))!r}")
    if len(report["by_model"]) > 1:
        log("cost by model: " + ", ".join(f"{model} ${row['cost']:.4f} ({row['requests']} requests)"
                                          for model, row in report["by_model"].items()))


def _remove_store(path: Path) -> None:
    for leftover in (path, *(path.with_name(path.name + suffix) for suffix in ("-wal", "-shm", "-journal"))):
        leftover.unlink(missing_ok=True)
