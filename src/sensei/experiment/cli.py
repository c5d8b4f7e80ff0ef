"""``sensei experiment SPEC.yaml [--address ADDR] [--report]``."""

from __future__ import annotations

from sensei.errors import SenseiError


def register(sub) -> None:
    """Add ``sensei experiment``."""
    p = sub.add_parser("experiment", help="methods x seeds x envs as Ray Tune trials (resumable), then the report")
    p.add_argument("spec", help="experiment spec YAML (see sensei.experiment.spec)")
    p.add_argument("--address", help="an existing Ray cluster (e.g. HOST:6379); default: a local Ray. "
                                     "The experiment folder must be on storage every node sees")
    p.add_argument("--num-cpus", type=int, help="CPUs of the local Ray (default: all cores)")
    p.add_argument("--report", action="store_true", help="only aggregate the finished trials into the report")
    p.set_defaults(func=_experiment)


def _experiment(args) -> int:
    try:
        from sensei.experiment.report import write_experiment_report
        from sensei.experiment.runner import current_summary, print_summary, run_experiment
    except ImportError as err:
        raise SenseiError(f"sensei experiment needs Ray Tune and rliable ({err.name} is missing): "
                          "pip install 'sensei[experiment]'") from err
    from sensei.experiment.spec import load_spec, output_dir

    spec = load_spec(args.spec)
    out = output_dir(spec, args.spec)
    if args.report:  # what has finished so far, also while a run is going or after a stop
        if not out.exists():
            raise SenseiError(f"{out} does not exist yet; run `sensei experiment {args.spec}` first")
        summary = current_summary(spec, out)
    else:
        summary = run_experiment(spec, out, address=args.address, num_cpus=args.num_cpus)
        print_summary(summary)
    report = write_experiment_report(summary, out)
    print(f"report: {report}")
    return 1 if summary["counts"]["failed"] or summary["counts"]["blocked"] else 0
