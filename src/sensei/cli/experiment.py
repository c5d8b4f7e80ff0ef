"""``sensei experiment SPEC.yaml [--address ADDR | --ray] [--report]`` (``--example`` prints a spec)."""

from __future__ import annotations

import argparse
from pathlib import Path

from sensei.errors import SenseiError


def spec_docs() -> tuple[str, str]:
    """(the spec format in words, an example spec YAML), from :mod:`sensei.experiment.spec`'s docstring,
    read without importing it (it imports the agent, hence torch: ``--help`` must not)."""
    import ast
    import textwrap

    doc = ast.get_docstring(ast.parse((Path(__file__).parents[1] / "experiment" / "spec.py").read_text())) or ""
    intro, _, rest = doc.partition("::\n")
    lines = rest.splitlines()
    block = []
    for line in lines:
        if line.strip() and not line.startswith(" "):
            break
        block.append(line)
    after = "\n".join(lines[len(block):]).strip()
    example = textwrap.dedent("\n".join(block)).strip() + "\n"
    words = (intro.strip() + ":").replace("``", "`")
    return words + "\n\n" + textwrap.indent(example, "    ") + "\n" + after.replace("``", "`"), example


def register(sub) -> None:
    """Add ``sensei experiment``."""
    import textwrap

    words, _ = spec_docs()
    intro = textwrap.fill("Run every trial of an experiment spec (methods x seeds x envs x variants), resumably, "
                          "on this machine (as many trials at a time as cpus_per_trial fits in its cores) or on a "
                          "Ray cluster (--address), then aggregate them into OUT/report/report.md (needs "
                          "pip install 'sensei[experiment]').", 88)
    p = sub.add_parser(
        "experiment", help="methods x seeds x envs as trials on this machine or Ray (resumable), then the report",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=f"{intro}\n\n{words}\n\n`sensei experiment --example > my.yaml` writes this example to "
                    "start from.")
    p.add_argument("spec", nargs="?", help="experiment spec YAML (format above; --example prints one)")
    p.add_argument("--example", action="store_true", help="print an example spec (every key, commented) and exit")
    p.add_argument("--address", help="run the trials on an existing Ray cluster (e.g. HOST:6379); default: on "
                                     "this machine. The experiment folder must be on storage every node sees")
    p.add_argument("--ray", action="store_true", help="run the trials as Ray Tune trials on a local Ray")
    p.add_argument("--num-cpus", type=int, help="cores the trials may use on this machine (default: all)")
    p.add_argument("--report", action="store_true", help="only aggregate the finished trials into the report")
    p.add_argument("--from-summaries", type=Path, metavar="DIR", dest="from_summaries",
                   help="with --report: build the report from the summary folders in DIR alone (into DIR/report), "
                        "without the experiment's own folder")
    p.add_argument("--summaries", type=Path, metavar="DIR",
                   help="only write each finished trial's small summary (counts, episodes, eval curve, mean R_psi "
                        "of the frames it visited, coverage; sensei.experiment.summary) as DIR/<trial>.json, to "
                        "commit while the rest runs")
    p.set_defaults(func=_experiment)


def _experiment(args) -> int:
    if args.example:
        print(spec_docs()[1], end="")
        return 0
    if args.spec is None:
        raise SenseiError("sensei experiment needs a spec YAML: sensei experiment SPEC.yaml "
                          "(`sensei experiment --example > SPEC.yaml` writes one to start from)")
    try:
        from sensei.experiment.report import write_experiment_report  # lazy for start-up time (numpy)
        from sensei.experiment.runner import current_summary, print_summary, run_experiment
    except ImportError as err:
        raise SenseiError(f"sensei experiment needs rliable for its report ({err.name} is missing): "
                          "pip install 'sensei[experiment]'") from err
    from sensei.experiment.spec import load_spec, output_dir  # lazy for start-up time (torch)

    spec = load_spec(args.spec)
    out = output_dir(spec, args.spec)
    if args.from_summaries is not None:
        from sensei.experiment.archive import summaries_as_runs

        if not args.from_summaries.is_dir():
            raise SenseiError(f"{args.from_summaries} is not a folder of trial summaries",
                              fix=f"write one with `sensei experiment {args.spec} --summaries DIR`")
        report = write_experiment_report(summaries_as_runs(spec, args.from_summaries), args.from_summaries)
        print(f"report: {report}")
        return 0
    if args.summaries is not None:
        from sensei.experiment.archive import write_summaries

        written, kept = write_summaries(spec, out, args.summaries)
        print(f"summaries: {len(written)} written, {len(kept)} up to date in {args.summaries}")
        return 0
    if args.report:  # what has finished so far, also while a run is going or after a stop
        if not out.exists():
            raise SenseiError(f"{out} does not exist yet; run `sensei experiment {args.spec}` first")
        summary = current_summary(spec, out)
    else:
        summary = run_experiment(spec, out, address=args.address, num_cpus=args.num_cpus, ray=args.ray)
        print_summary(summary)
    report = write_experiment_report(summary, out)
    print(f"report: {report}")
    return 1 if summary["counts"]["failed"] or summary["counts"]["blocked"] else 0
