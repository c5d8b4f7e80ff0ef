"""The ``sensei`` command line: one module of this package per group of subcommands, each with
``register(subparsers)``; they import the phases only when a command runs, so ``--help`` is fast.

A failure a user can act on (a :class:`SenseiError`, or an OS error such as a full disk) is printed as one
redacted line, what is wrong then how to fix it (``problem; fix``), exit status 2; Ctrl-C exits with 130,
SIGTERM (handled the same way) with 143, and the same command resumes.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from sensei import __version__
from sensei.errors import SenseiError, os_error_message
from sensei.guard import TERMINATED_EXIT, Terminated, sigterm_as_interrupt
from sensei.paths import LOCK_FILE

# Modules with ``register(subparsers)``; each adds its subcommands and sets ``func``.
COMMAND_MODULES = [
    "sensei.cli.envs",
    "sensei.cli.run",
    "sensei.cli.labeling",
    "sensei.cli.motif",
    "sensei.cli.stages",
    "sensei.cli.report",
    "sensei.cli.experiment",
    "sensei.doctor",
]


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every phase's subcommands."""
    parser = argparse.ArgumentParser(
        prog="sensei", description="Semantic exploration guided by foundation models (SENSEI).")
    parser.add_argument("--version", action="version", version=f"sensei {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def _version() -> str:
    return __version__


# argparse dests that name a folder the command writes into.
_OUTPUT_FOLDERS = ("run_dir", "out")


def _run(args) -> int:
    """``args.func(args)``; when it fails, a folder that this command created and left without a file
    (e.g. ``sensei train --env foo:bar --run-dir r1``) is removed again."""
    from pathlib import Path

    fresh = []
    for dest in _OUTPUT_FOLDERS:
        value = getattr(args, dest, None)
        if isinstance(value, (str, Path)) and str(value):
            path = Path(value).absolute()
            while not path.parent.exists():  # the topmost folder the command would create
                path = path.parent
            if not path.exists():
                fresh.append(path)
    try:
        return int(args.func(args) or 0)
    except BaseException:
        for path in fresh:
            _remove_if_empty(path)
        raise


def _remove_if_empty(folder) -> None:
    """Delete ``folder`` when it holds nothing but empty folders and lock files."""
    import shutil

    if not folder.is_dir() or any(p.is_file() and p.name != LOCK_FILE for p in folder.rglob("*")):
        return
    shutil.rmtree(folder, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``sensei`` console script."""
    import warnings

    from sensei.errors import show_warning

    parser = build_parser()
    args = parser.parse_args(argv)
    previous, warnings.showwarning = warnings.showwarning, show_warning  # one line each, no source line
    try:
        return _main(args)
    finally:
        warnings.showwarning = previous


def _main(args) -> int:
    try:
        with sigterm_as_interrupt():  # SIGTERM (schedulers, timeout, Docker) takes the Ctrl-C path
            return _run(args)
    except SenseiError as err:
        print(f"sensei: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # a full disk, a read-only folder, a path through a file: one line naming it
        print(f"sensei: error: {os_error_message(err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:
        what = "terminated (SIGTERM)" if isinstance(err, Terminated) else "interrupted"
        print(f"sensei: {what}; re-run the same command to resume", file=sys.stderr)
        return TERMINATED_EXIT if isinstance(err, Terminated) else 130

