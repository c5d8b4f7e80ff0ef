"""One process per folder, and SIGTERM treated like Ctrl-C.

**Folder locks.** A run folder (and an annotation job's folder, a pipeline or an experiment folder)
is held by one process for its whole run: :func:`hold` takes an OS-level lock on ``FOLDER/.lock``
(``fcntl.lockf``, a POSIX record lock: released by the kernel when the process dies, however it
dies, and not inherited by forked env workers), and writes the holder's PID, command line and start
time into the file for the message a second process gets: it is refused at once with one line
naming the holder and the fix. Within one process the lock is re-entrant: a pipeline that drives a
folder and the trainer it calls on that folder share one lock.

**SIGTERM.** :func:`sigterm_as_interrupt` makes SIGTERM (what schedulers, ``timeout``, Docker and
Ray send) raise :class:`Terminated`, a ``KeyboardInterrupt``: every Ctrl-C path (checkpoint, commit
what is done) runs for it too, and the CLI exits with :data:`TERMINATED_EXIT` (143). A training loop
defers it to its next step boundary (:func:`check_terminated`), so its checkpoint never holds half a
step; an annotation job stops sending and stores the answers in flight (``sensei.labeling.job``).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from sensei.errors import SenseiError, redact
from sensei.paths import LOCK_FILE

#: The exit status of a run stopped by SIGTERM (128 + 15, what the shell reports).
TERMINATED_EXIT = 143


class FolderBusy(SenseiError):
    """Another process holds the folder."""


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived: handled like Ctrl-C, reported with exit status 143."""


class _Held:
    def __init__(self, fd: int):
        self.fd, self.count = fd, 1


_HELD: dict[str, _Held] = {}
_GUARD = threading.RLock()


def _key(folder: Path) -> str:
    return os.path.realpath(folder / LOCK_FILE)


def holder(folder: str | os.PathLike) -> dict | None:
    """What the lock file of ``folder`` says about its (last) holder, or None."""
    try:
        text = (Path(folder) / LOCK_FILE).read_text()
        info = json.loads(text) if text.strip() else None
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) else None


def is_held_elsewhere(folder: str | os.PathLike) -> bool:
    """Whether another process holds ``folder`` now (this process's own locks do not count)."""
    path = Path(folder) / LOCK_FILE
    if _key(Path(folder)) in _HELD or not path.exists():
        return False
    try:
        fd = os.open(path, os.O_RDWR)
    except OSError:
        return False
    try:
        fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    else:
        fcntl.lockf(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def busy_message(folder: str | os.PathLike, what: str = "run folder") -> str:
    """The one line a second process gets."""
    info = holder(folder) or {}
    pid = info.get("pid")
    who = (f"process {pid} (`{info.get('command', '?')}`, started {info.get('started', '?')})"
           if pid else "another process")
    stop = f"stop it (kill {pid})" if pid else "stop it"
    return redact(f"{what} {folder} is in use by {who}; wait for it to finish or {stop}, then re-run "
                  "(two processes on one folder would overwrite each other's work)")


def acquire(folder: str | os.PathLike, what: str = "run folder") -> None:
    """Take the lock of ``folder`` (creating the folder), or raise :class:`FolderBusy` at once.
    Re-entrant within a process; every call needs a matching :func:`release`."""
    folder = Path(folder)
    key = _key(folder)
    with _GUARD:
        held = _HELD.get(key)
        if held is not None:
            held.count += 1
            return
        folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(folder / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            raise FolderBusy(busy_message(folder, what)) from err
        try:
            info = {"pid": os.getpid(), "command": _command(),
                    "started": time.strftime("%Y-%m-%d %H:%M:%S")}
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        except OSError:
            pass  # a full disk: the lock holds all the same, the message just cannot name the holder
        _HELD[key] = _Held(fd)


def _command() -> str:
    """This process's command line as a user typed it (``sensei ...``), redacted and cut to 200 characters."""
    import shlex

    argv = list(sys.argv) or [sys.executable]
    name = Path(argv[0]).name
    if name in ("sensei", "cli.py", "__main__.py", "-m"):
        argv[0] = "sensei"
    text = redact(shlex.join(argv))
    return text if len(text) <= 200 else text[:197] + "..."


def release(folder: str | os.PathLike) -> None:
    """Give back one :func:`acquire` of ``folder``; the last one unlocks it."""
    key = _key(Path(folder))
    with _GUARD:
        held = _HELD.get(key)
        if held is None:
            return
        held.count -= 1
        if held.count == 0:
            del _HELD[key]
            try:
                fcntl.lockf(held.fd, fcntl.LOCK_UN)
            finally:
                os.close(held.fd)


def check_free(folder: str | os.PathLike, what: str = "run folder") -> None:
    """Raise :class:`FolderBusy` now when another process holds ``folder`` (before anything is read or
    cleaned in it); takes nothing."""
    acquire(folder, what)
    release(folder)


@contextlib.contextmanager
def hold(folder: str | os.PathLike, what: str = "run folder") -> Iterator[None]:
    """Hold ``folder``'s lock for the block (see :func:`acquire`)."""
    acquire(folder, what)
    try:
        yield
    finally:
        release(folder)


# -- SIGTERM -------------------------------------------------------------------------------
_MODES: list[bool] = []  # one entry per open sigterm_as_interrupt block: True = deferred
_PENDING = threading.Event()  # a SIGTERM arrived in a deferred block and was not acted on yet
_TERMINATING = threading.Event()  # Terminated was raised: a second SIGTERM changes nothing


def _on_sigterm(signum, frame) -> None:
    if _TERMINATING.is_set():
        return  # already stopping: let the checkpoint / commit in progress finish
    if _MODES and _MODES[-1]:
        _PENDING.set()  # the loop raises at its next safe point (check_terminated)
        return
    _TERMINATING.set()
    raise Terminated()


def check_terminated() -> None:
    """Raise :class:`Terminated` when a SIGTERM arrived in a deferred block (call it where the state is whole)."""
    if _PENDING.is_set() and not _TERMINATING.is_set():
        _PENDING.clear()
        _TERMINATING.set()
        raise Terminated()


@contextlib.contextmanager
def sigterm_as_interrupt(defer: bool = False) -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`Terminated` (a KeyboardInterrupt): at once, or with ``defer``
    at the next :func:`check_terminated` (a training loop's step boundary, so that a step is never half
    stored), and at the latest when the block ends. Main thread only; elsewhere, or when another handler
    than the default is installed (Ray, a test harness), a no-op. Blocks nest."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    try:
        previous = signal.getsignal(signal.SIGTERM)
    except (ValueError, OSError):
        yield
        return
    if previous is not _on_sigterm and previous not in (signal.SIG_DFL, None):
        yield
        return
    outermost = previous is not _on_sigterm
    if outermost:
        _PENDING.clear()
        _TERMINATING.clear()
        signal.signal(signal.SIGTERM, _on_sigterm)
    _MODES.append(defer)
    failed = False
    try:
        yield
    except BaseException:
        failed = True
        raise
    finally:
        _MODES.pop()
        if outermost:
            signal.signal(signal.SIGTERM, previous)
        if defer and not failed and not (_MODES and _MODES[-1]):
            check_terminated()  # it arrived after the last safe point: the caller stops here
