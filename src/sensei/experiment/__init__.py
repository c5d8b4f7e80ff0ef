"""``sensei experiment SPEC.yaml``: methods x seeds x envs (x variants) as Ray Tune trials, and their report.

Needs ``pip install 'sensei[experiment]'`` (Ray Tune, rliable). :func:`load_spec` reads a
spec, :func:`run_experiment` runs (or resumes) it, :func:`write_experiment_report` aggregates.
"""

__all__ = ["ExperimentSpec", "load_spec", "output_dir", "run_experiment", "write_experiment_report"]


def __getattr__(name: str):  # imported on first use: the CLI's --help loads no torch
    if name in ("ExperimentSpec", "load_spec", "output_dir"):
        from sensei.experiment import spec

        return getattr(spec, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def run_experiment(*args, **kwargs):
    """See :func:`sensei.experiment.runner.run_experiment`."""
    from sensei.experiment.runner import run_experiment as run

    return run(*args, **kwargs)


def write_experiment_report(*args, **kwargs):
    """See :func:`sensei.experiment.report.write_experiment_report`."""
    from sensei.experiment.report import write_experiment_report as write

    return write(*args, **kwargs)
