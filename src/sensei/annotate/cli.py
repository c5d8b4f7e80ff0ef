"""``sensei annotate RUN_DIR``: label observation pairs of a collected run with a VLM or the oracle."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from sensei.annotate.annotators import Annotator, OracleAnnotator
from sensei.annotate.job import (Annotators, JobProgress, JobSettings, env_id_of, open_job, parse_models,
                                 plan_pairs, run_job)
from sensei.annotate.pricing import estimate, load_prices
from sensei.annotate.prompts import PromptTemplate, default_prompt, load_prompt
from sensei.annotate.store import LabelStore, job_path
from sensei.data.reader import read_steps
from sensei.errors import ConfigError, SenseiError
from sensei.paths import REPLAY_DIR, label_store_paths


def register(subparsers) -> None:
    """Add the ``annotate`` subcommand."""
    p = subparsers.add_parser(
        "annotate", help="label observation pairs with a VLM (or the oracle) into a label store",
        description="Sample observation pairs from RUN_DIR's replay and ask an annotator which is more "
                    "interesting. Labels go to RUN_DIR/annotations/JOB/labels.sqlite; re-running the same "
                    "command resumes the job without re-sending completed pairs.")
    p.add_argument("run_dir", metavar="RUN_DIR", help="a collected run folder (with replay/)")
    p.add_argument("--annotator", choices=("openai", "oracle", "transformers"), default="openai")
    p.add_argument("--job", help="job name (default: the annotator's name)")
    p.add_argument("--pairs", type=int, default=1000, help="number of pairs in the job (more extends it)")
    p.add_argument("--seed", type=int, default=0, help="pair sampling and presentation-order seed")
    p.add_argument("--contrastive", type=float, default=0.0, metavar="SHARE",
                   help="PRIVILEGED: share of pairs drawn across the oracle-score threshold "
                        "(the paper's Robodesk pre-filter); 0 = uniform pairs")
    p.add_argument("--contrastive-threshold", type=float, default=0.0, metavar="SCORE",
                   help="oracle score above which a step counts as interesting (default 0)")
    p.add_argument("--same-episode", action="store_true", help="allow pairs from the same episode")
    p.add_argument("--views", default="main",
                   help="comma-separated annotation frames; with two (e.g. main,left) a pair is kept "
                        "only when both views agree (paper, Robodesk)")
    p.add_argument("--train-view", help="the frame R_psi trains on (default: the first view)")
    p.add_argument("--prompt", help="robodesk | general | minihack | pokemon | PATH.yaml | PATH.txt "
                                    "(default: the env family's prompt, else general)")
    p.add_argument("--env", help="env id, when RUN_DIR has no config.yaml")
    p.add_argument("--concurrency", type=int, default=16, help="requests in flight")
    p.add_argument("--limit", type=int, help="send at most this many requests in this invocation")
    p.add_argument("--dry-run", action="store_true", help="print pair count, tokens and cost; send nothing")
    p.add_argument("--report", action="store_true", help="print the job's labels, position bias and cost")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    remote = p.add_argument_group("openai (any OpenAI-compatible endpoint)")
    remote.add_argument("--base-url", help="e.g. http://localhost:8000/v1 for vLLM (default: OpenAI)")
    remote.add_argument("--model", default="gpt-4o",
                        help="model id for every view (default gpt-4o), or one per view: "
                             "VIEW=MODEL,... e.g. right=gpt-4-turbo,left=gpt-4o")
    remote.add_argument("--api-key-env", default="OPENAI_API_KEY",
                        help="environment variable holding the API key (never stored)")
    remote.add_argument("--temperature", type=float, default=0.2)
    remote.add_argument("--detail", choices=("low", "high", "auto"), default="low", help="image detail")
    remote.add_argument("--max-tokens", type=int, help="reply length cap (default: from the prompt)")
    remote.add_argument("--timeout", type=float, default=60.0, help="seconds per attempt")
    remote.add_argument("--retries", type=int, default=6, help="retries on 429/5xx/timeouts")
    remote.add_argument("--rate-limit", type=float, help="requests per second at most")
    remote.add_argument("--prices", help="YAML/JSON {model: {input: USD/1M, output: USD/1M}}")
    local = p.add_argument_group("transformers (a local VLM)")
    local.add_argument("--model-path", help="folder of a transformers image-text-to-text model")
    local.add_argument("--device", default="auto", help="auto | cpu | cuda | cuda:N")
    oracle = p.add_argument_group("oracle")
    oracle.add_argument("--margin", type=float, default=0.0, help="oracle scores this close are a tie (2)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run, dry-run or report one annotation job."""
    run_dir = Path(args.run_dir)
    job = args.job or args.annotator
    if args.report:
        return _print_report(run_dir, job)
    if not (run_dir / REPLAY_DIR).exists():
        raise SenseiError(f"{run_dir} has no {REPLAY_DIR}/ folder: pass a run folder written by `sensei collect`")
    views = tuple(v.strip() for v in args.views.split(",") if v.strip())
    if not views:
        raise ConfigError("--views needs at least one frame name, e.g. main")
    if args.pairs < 1 or args.concurrency < 1:
        raise ConfigError("--pairs and --concurrency must be >= 1")
    settings = JobSettings(job=job, num_pairs=args.pairs, seed=args.seed, views=views,
                           train_view=args.train_view or views[0], contrastive=args.contrastive,
                           contrastive_threshold=args.contrastive_threshold,
                           same_episode=args.same_episode, concurrency=args.concurrency, limit=args.limit)
    env_id = args.env or env_id_of(run_dir)
    prompt = load_prompt(args.prompt or default_prompt(env_id)) if args.annotator != "oracle" else None
    max_tokens = args.max_tokens or max(16, 2 * (prompt.expected_completion_tokens if prompt else 0))
    models = _models(args, views)
    if args.dry_run:
        return _dry_run(run_dir, settings, args, models, prompt, max_tokens)
    annotator = _make_annotators(args, models, max_tokens)
    store, added = open_job(run_dir, settings, annotator, prompt, env_id)
    try:
        counts = store.counts()
        total = sum(counts.values())
        print(f"job {job}: {total} pairs ({added} new, {counts['pending']} to label) -> {store.path}")
        if total < args.pairs:
            print(f"note: the replay holds only {total} distinct pairs for these settings")
        result = _run_with_progress(run_dir, store, annotator, prompt, settings, counts, args.no_progress)
        counts = store.counts()
    finally:
        store.close()
    print(f"done {counts['done']}, invalid {counts['invalid']}, pending {counts['pending']}; "
          f"{result.sent} requests sent, {result.failed} failed; spent ${result.spent:.4f}")
    if counts["pending"]:
        print("re-run the same command to label the pending pairs")
    return 0


def _models(args: argparse.Namespace, views: tuple[str, ...]) -> dict[str, str]:
    """The model of each view (the annotator's name for the oracle and local annotators)."""
    if args.annotator == "openai":
        return parse_models(args.model, views)
    if "=" in args.model:
        raise ConfigError(f"one model per view (--model {args.model}) needs --annotator openai")
    return {view: args.annotator for view in views}


def _make_annotators(args: argparse.Namespace, models: dict[str, str], max_tokens: int) -> Annotators:
    """One annotator, or one per view when the views have different models."""
    if args.annotator == "oracle":
        return OracleAnnotator(margin=args.margin)
    if args.annotator == "transformers":
        from sensei.annotate.local import TransformersAnnotator

        if not args.model_path:
            raise ConfigError("--annotator transformers needs --model-path FOLDER (a saved transformers VLM)")
        return TransformersAnnotator(args.model_path, device=args.device, max_new_tokens=max_tokens,
                                     temperature=args.temperature)
    from sensei.annotate.openai_annotator import OpenAIAnnotator

    prices = load_prices(args.prices)
    by_model: dict[str, Annotator] = {}
    for model in dict.fromkeys(models.values()):
        by_model[model] = OpenAIAnnotator(
            model, base_url=args.base_url, api_key_env=args.api_key_env, temperature=args.temperature,
            detail=args.detail, max_tokens=max_tokens, timeout=args.timeout, retries=args.retries,
            rate_limit=args.rate_limit, max_connections=args.concurrency, prices=prices)
    if len(by_model) == 1:
        return next(iter(by_model.values()))
    return {view: by_model[model] for view, model in models.items()}


def _run_with_progress(run_dir: Path, store: LabelStore, annotator: Annotators, prompt: PromptTemplate | None,
                       settings: JobSettings, counts: dict[str, int], quiet: bool) -> JobProgress:
    if quiet or counts["pending"] == 0:
        return run_job(run_dir, store, annotator, prompt, settings)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    start, closed_before = time.monotonic(), counts["done"] + counts["invalid"]
    columns = (TextColumn("annotate"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[rate]:.1f} pairs/s"), TextColumn("${task.fields[spent]:.4f}"),
               TimeRemainingColumn())
    with Progress(*columns) as bar:
        task = bar.add_task("annotate", total=sum(counts.values()), completed=closed_before, rate=0.0,
                            spent=store.spent())

        def on_progress(p: JobProgress) -> None:
            rate = (p.closed - closed_before) / max(time.monotonic() - start, 1e-9)
            bar.update(task, completed=p.closed, rate=rate, spent=p.spent)

        return run_job(run_dir, store, annotator, prompt, settings, on_progress)


def _dry_run(run_dir: Path, settings: JobSettings, args: argparse.Namespace, models: dict[str, str],
             prompt: PromptTemplate | None, max_tokens: int) -> int:
    path = job_path(run_dir, settings.job)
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
    uses_prompt = args.annotator != "oracle"
    prices = load_prices(args.prices)
    frame_size = (224, 224)
    if sample_ref is not None:
        view = settings.views[0]
        frame_size = read_steps(run_dir, [sample_ref], keys=(), views=(view,))[sample_ref].frames[view].shape[:2]
    est = estimate(pairs, models, prompt if uses_prompt else None, prices, args.detail, max_tokens,
                   frame_size, context_done)
    print(f"job {settings.job}: {est.pairs} pairs to label, {est.requests} requests "
          f"({len(settings.views)} view(s) each)")
    if not uses_prompt:
        print("oracle annotator: no tokens, no cost")
        return 0
    print(f"estimated tokens: {est.prompt_tokens:,} prompt + {est.completion_tokens:,} completion "
          f"(prompt {prompt.name}, image detail {args.detail})")
    unpriced = [m for m in est.cost_by_model if not prices.known(m)]
    if unpriced:
        print(f"estimated cost: unknown (no price for {', '.join(map(repr, unpriced))}; add one with --prices FILE)")
        return 0
    several = len(est.cost_by_model) > 1
    rates = ", ".join(f"{m}{f' ${cost:.4f}' if several else ''} at ${prices.lookup(m)[0]}/${prices.lookup(m)[1]}"
                      for m, cost in est.cost_by_model.items())
    print(f"estimated cost: ${est.cost:.4f} ({rates} per 1M tokens in/out)")
    return 0


def _print_report(run_dir: Path, job: str) -> int:
    path = job_path(run_dir, job)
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
    print(f"job {job}: annotator {meta.get('annotator')}, model {meta.get('model')}, prompt {meta.get('prompt')} "
          f"({meta.get('prompt_version')}), views {meta.get('views')}")
    print(f"pairs: {json.dumps(report['pairs'])}; canonical labels of done pairs: {json.dumps(report['labels'])}")
    if report["first_share"] is not None:
        print(f"position bias: first image {report['first_share']:.1%}, second image {report['second_share']:.1%} "
              f"of the 0/1 answers as presented {json.dumps(report['answers_as_presented'])}")
    if report["view_agreement"] is not None:
        print(f"view agreement: {report['view_agreement']:.1%} ({report['disagreeing_pairs']} pairs dropped)")
    context_cost = float(meta.get("context_cost", 0))
    print(f"requests: {report['requests']} ({report['retries']} retries, {report['unparseable']} unparseable, "
          f"{report['failed']} failed); tokens {report['prompt_tokens']:,} prompt + "
          f"{report['completion_tokens']:,} completion; cost ${report['cost'] + context_cost:.4f}")
    if len(report["by_model"]) > 1:
        print("cost by model: " + ", ".join(f"{model} ${row['cost']:.4f} ({row['requests']} requests)"
                                            for model, row in report["by_model"].items()))
    return 0
