"""``sensei annotate RUN_DIR``: label observation pairs of a collected run with a VLM or the oracle.

A thin layer over :mod:`sensei.labeling.session`: the flags are shortcuts for ``annotate.*`` config
keys (``--pairs 500`` = ``--set annotate.pairs=500``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sensei.cli.args import add_config_arguments, config_from_args

# argparse dest -> config key, for the flags that are config shortcuts.
FLAGS = {name: f"annotate.{name}" for name in (
    "annotator", "job", "pairs", "seed", "contrastive", "contrastive_threshold", "same_episode", "train_view",
    "prompt", "concurrency", "limit", "base_url", "model", "api_key_env", "temperature", "detail", "max_tokens",
    "timeout", "retries", "rate_limit", "prices", "model_path", "device", "margin")}


def register(subparsers) -> None:
    """Add the ``annotate`` subcommand."""
    p = subparsers.add_parser(
        "annotate", help="label observation pairs with a VLM (or the oracle) into a label store",
        description="Sample observation pairs from RUN_DIR's replay and ask an annotator which is more "
                    "interesting. Labels go to RUN_DIR/annotations/JOB/labels.sqlite; re-running the same "
                    "command resumes the job without re-sending completed pairs.")
    p.add_argument("run_dir", metavar="RUN_DIR", help="a collected run folder (with replay/)")
    p.add_argument("--annotator", choices=("openai", "oracle", "transformers"), help="who answers (default openai)")
    p.add_argument("--job", help="job name (default: the annotator's name)")
    p.add_argument("--pairs", type=int, help="number of pairs in the job (more extends it)")
    p.add_argument("--seed", type=int, help="pair sampling and presentation-order seed")
    p.add_argument("--contrastive", type=float, metavar="SHARE",
                   help="PRIVILEGED: share of pairs drawn across the oracle-score threshold "
                        "(the paper's Robodesk pre-filter); 0 = uniform pairs")
    p.add_argument("--contrastive-threshold", type=float, metavar="SCORE",
                   help="oracle score above which a step counts as interesting (default 0)")
    p.add_argument("--same-episode", action="store_true", default=None, help="allow pairs from the same episode")
    p.add_argument("--views",
                   help="comma-separated annotation frames; with two (e.g. main,left) a pair is kept "
                        "only when both views agree (paper, Robodesk)")
    p.add_argument("--train-view", help="the frame R_psi trains on (default: the first view)")
    p.add_argument("--prompt", help="robodesk | general | minihack | pokemon | PATH.yaml | PATH.txt "
                                    "(default: the env family's prompt, else general)")
    p.add_argument("--env", help="env id, when RUN_DIR has no config.yaml")
    p.add_argument("--concurrency", type=int, help="requests in flight")
    p.add_argument("--limit", type=int, help="send at most this many requests in this invocation")
    p.add_argument("--dry-run", action="store_true", help="print pair count, tokens and cost; send nothing")
    p.add_argument("--report", action="store_true", help="print the job's labels, position bias and cost")
    p.add_argument("--reask-unparseable", action="store_true",
                   help="ask again the pairs that ended invalid because a reply gave no answer (only those "
                        "views are sent, and paid for, again)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_arguments(p, env=False, steps=False, seed=False)
    remote = p.add_argument_group("openai (any OpenAI-compatible endpoint)")
    remote.add_argument("--base-url", help="e.g. http://localhost:8000/v1 for vLLM (default: OpenAI)")
    remote.add_argument("--model", help="model id for every view (default gpt-4o), or one per view: "
                                        "VIEW=MODEL,... e.g. right=gpt-4-turbo,left=gpt-4o")
    remote.add_argument("--api-key-env",
                        help="environment variable holding the API key (never stored); none = the server "
                             "needs no key")
    remote.add_argument("--temperature", type=float, help="sampling temperature (default 0.2)")
    remote.add_argument("--detail", choices=("low", "high", "auto"), help="image detail")
    remote.add_argument("--max-tokens", type=int, help="reply length cap (default: from the prompt)")
    remote.add_argument("--timeout", type=float, help="seconds per attempt")
    remote.add_argument("--retries", type=int, help="retries on 429/5xx/timeouts")
    remote.add_argument("--rate-limit", type=float, help="requests per second at most")
    remote.add_argument("--prices", help="YAML/JSON {model: {input: USD/1M, output: USD/1M}}")
    local = p.add_argument_group("transformers (a local VLM)")
    local.add_argument("--model-path", help="folder of a transformers image-text-to-text model")
    local.add_argument("--device", help="auto | cpu | cuda | cuda:N")
    oracle = p.add_argument_group("oracle")
    oracle.add_argument("--margin", type=float, help="oracle scores this close are a tie (2)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run, dry-run or report one annotation job."""
    from sensei.labeling.session import dry_run, print_report, run_annotation  # lazy for start-up time (numpy)

    run_dir = Path(args.run_dir)
    extra = {"annotate.progress": False} if args.no_progress else {}
    if args.views is not None:
        extra["annotate.views"] = [v.strip() for v in args.views.split(",") if v.strip()]
    cfg = config_from_args(args, extra, flags=FLAGS).annotate
    if args.report:
        print_report(run_dir, cfg.job or cfg.annotator)
    elif args.dry_run:
        dry_run(run_dir, cfg, env_id=args.env)
    else:
        run_annotation(run_dir, cfg, env_id=args.env, reask_unparseable=args.reask_unparseable)
    return 0
