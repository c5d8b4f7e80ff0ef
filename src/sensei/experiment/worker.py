"""``python -m sensei.experiment.worker STEP.json``: run one experiment step in this process.

``STEP.json`` holds :meth:`sensei.experiment.tasks.Step.data`: a :mod:`sensei.phases` function
name and its keyword arguments (a ``cfg`` mapping is rebuilt with :func:`sensei.config.from_dict`).
Exit status: 0 done, 2 a sensei error (its message is the last line of the output), 130 interrupted
(143 on SIGTERM, handled like Ctrl-C).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from sensei.errors import SenseiError
from sensei.guard import TERMINATED_EXIT, Terminated, sigterm_as_interrupt


def run_step_data(data: dict[str, Any]) -> Any:
    """Call the phase that ``data`` names with its keyword arguments; returns the phase's result."""
    from sensei import phases
    from sensei.config import from_dict
    from sensei.experiment.tasks import CONFIG_PHASES

    phase, kwargs = data["phase"], dict(data["kwargs"])
    if phase not in CONFIG_PHASES + ("annotate", "distill", "finetune"):
        raise SenseiError(f"unknown experiment phase {phase!r}; re-run `sensei experiment` to rebuild the steps")
    if phase in CONFIG_PHASES:
        kwargs["cfg"] = from_dict(kwargs["cfg"])
    return phases.PHASES[phase](**kwargs)


def main(args: list[str]) -> int:
    """Run the step in ``args[0]``; errors are printed as one line naming the fix."""
    if len(args) != 1:
        print("usage: python -m sensei.experiment.worker STEP.json", file=sys.stderr)
        return 2

    try:
        with sigterm_as_interrupt():
            result = run_step_data(json.loads(Path(args[0]).read_text()))
    except SenseiError as err:
        print(f"sensei: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:
        print("sensei: interrupted; re-run the experiment to resume", file=sys.stderr)
        return TERMINATED_EXIT if isinstance(err, Terminated) else 130
    print(f"done: {result}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
