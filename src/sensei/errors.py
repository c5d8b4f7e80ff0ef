"""Errors a user can act on, each with the fix when one is known. The CLI prints them as one line and
exits with status 2.

Every message goes through :func:`redact` (the API key's value, any piece of it of 8 characters or more,
and any ``sk-``-style token become ``***``), so whatever a server echoes never reaches a terminal, a log
or a label store.
"""

from __future__ import annotations

import errno
import os
import re
from pathlib import Path

_SECRETS: set[str] = set()
# OpenAI-style keys: sk-..., sk-proj-..., with at least 8 characters after the prefix.
_TOKEN = re.compile(r"\bsk-[A-Za-z0-9_\-]{8,}")


def register_secret(value: str | None) -> None:
    """Remember a secret (an API key's value) so that :func:`redact` removes it from every message."""
    if value and len(value) >= 4:
        _SECRETS.add(value)


#: Any piece of a registered secret at least this long is redacted (a server may echo a key without its
#: ``sk-`` prefix, or cut it).
SECRET_PIECE = 8


def redact(text: object) -> str:
    """``text`` with every registered secret, and every piece of one of at least :data:`SECRET_PIECE`
    characters, replaced by ``***``, and every sk- token by ``sk-***``."""
    out = _TOKEN.sub("sk-***", str(text))
    for secret in sorted(_SECRETS, key=len, reverse=True):
        out = out.replace(secret, "***")
        if len(secret) > SECRET_PIECE:
            out = _redact_pieces(out, secret)
    return out


def _redact_pieces(text: str, secret: str) -> str:
    """``text`` with every run of characters covered by a SECRET_PIECE-long piece of ``secret`` as ``***``."""
    covered: list[tuple[int, int]] = []
    for i in range(len(secret) - SECRET_PIECE + 1):
        piece = secret[i:i + SECRET_PIECE]
        start = text.find(piece)
        while start != -1:
            covered.append((start, start + SECRET_PIECE))
            start = text.find(piece, start + 1)
    if not covered:
        return text
    covered.sort()
    out, pos, run_start, run_end = [], 0, covered[0][0], covered[0][1]
    for start, end in covered[1:] + [(len(text) + 1, len(text) + 1)]:
        if start <= run_end:
            run_end = max(run_end, end)
            continue
        out += [text[pos:run_start], "***"]
        pos, run_start, run_end = run_end, start, end
    return "".join(out) + text[pos:]


def forget_secret(value: str) -> None:
    """Stop redacting ``value`` (tests that register throwaway keys)."""
    _SECRETS.discard(value)


def warn(message: str) -> None:
    """Print a warning the user should see (one line on stderr, redacted)."""
    import sys

    print(f"sensei: warning: {redact(message)}", file=sys.stderr, flush=True)


_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A ``warnings.showwarning`` that prints ``sensei: warning: ...`` (one redacted line, no source line);
    the CLI installs it, so a library's UserWarning reads like sensei's own."""
    text = _ANSI.sub("", str(message)).strip()
    text = re.sub(r"^WARN:\s*", "", text)  # gymnasium's prefix
    name = getattr(category, "__name__", "Warning")
    warn(text if name in ("UserWarning", "SkippedLabelWarning") else f"{text} ({name})")


class SenseiError(Exception):
    """Base class for errors a user can act on: ``problem`` says what is wrong, ``fix`` (optional) what
    to do about it. The CLI prints ``problem; fix`` as one line."""

    def __init__(self, problem: str = "", fix: str | None = None):
        super().__init__(problem)
        self.fix = fix

    @property
    def problem(self) -> str:
        """What is wrong, without the fix (redacted)."""
        return redact(self.args[0] if self.args else "")

    def __str__(self) -> str:
        return self.problem + (f"; {redact(self.fix)}" if self.fix else "")


class ConfigError(SenseiError):
    """An unknown config key, a bad value or an unknown preset."""


class EnvError(SenseiError):
    """An unknown environment id or a missing optional dependency."""


class StorageError(SenseiError):
    """A file could not be written or read because of the file system (full, read-only, not a folder)."""


# errno -> (what is wrong, what to do)
_OS_REASONS = {
    errno.ENOSPC: ("no space left on device", "free some space and re-run the same command (it resumes)"),
    errno.EDQUOT: ("disk quota exceeded", "free some space and re-run the same command (it resumes)"),
    errno.EROFS: ("read-only file system", "choose a folder on a writable file system"),
    errno.EACCES: ("permission denied", "choose a folder you can write to, or fix its permissions"),
    errno.EPERM: ("operation not permitted", "choose a folder you can write to, or fix its permissions"),
    errno.ENOTDIR: ("a part of the path is a file, not a folder", "choose another path"),
    errno.EISDIR: ("it is a folder, not a file", "name a file"),
    errno.EEXIST: ("it exists and is not a folder", "choose another path"),
    errno.ENOENT: ("no such file or folder", "check the path"),
    errno.ENAMETOOLONG: ("the name is too long", "choose a shorter path"),
}


def os_error_message(err: OSError, path: str | os.PathLike | None = None, verb: str = "write") -> str:
    """One line for an OS error: the path, what is wrong and what to do (``verb``: write or read)."""
    where = os.fspath(path) if path is not None else (err.filename or "a file")
    what, fix = _OS_REASONS.get(err.errno, (err.strerror or str(err), "check the path and the file system"))
    if err.errno in (errno.ENOTDIR, errno.EEXIST):
        blocker = next((p for p in (where, *map(os.fspath, Path(where).parents)) if os.path.isfile(p)), None)
        if blocker is not None:
            what = f"{blocker} is a file, not a folder"
    return redact(f"cannot {verb} {where}: {what}; {fix}")


def did_you_mean(name: str, choices, cutoff: float = 0.6, prefix: str = "") -> str:
    """``"; did you mean 'x'?"`` for the closest of ``choices`` to ``name`` (shown as ``prefix + x``),
    or ``""`` when none is close."""
    import difflib

    close = difflib.get_close_matches(str(name), [str(c) for c in choices], n=1, cutoff=cutoff)
    return f"; did you mean {prefix + close[0]!r}?" if close else ""
