"""``sensei experiment SPEC.yaml``: methods x seeds x envs (x variants) as Ray Tune trials, and their report.

Needs ``pip install 'sensei[experiment]'`` (Ray Tune, rliable). :func:`load_spec` reads a
spec, :func:`run_experiment` runs (or resumes) it, :func:`write_experiment_report` aggregates.
"""

from sensei.lazy import lazy_getattr

__all__ = ["ExperimentSpec", "load_spec", "output_dir", "run_experiment", "write_experiment_report"]

# Imported on first use: the CLI's --help loads no torch.
__getattr__ = lazy_getattr(__name__, {
    "ExperimentSpec": "sensei.experiment.spec", "load_spec": "sensei.experiment.spec",
    "output_dir": "sensei.experiment.spec", "run_experiment": "sensei.experiment.runner",
    "write_experiment_report": "sensei.experiment.report"})
