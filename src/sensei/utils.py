"""Small shared helpers: atomic file writes, JSONL logging, seeding, torch setup."""

from __future__ import annotations

import errno
import json
import os
import random
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from sensei.errors import ConfigError, StorageError, os_error_message


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` so that a crash leaves either the old or the new file."""
    atomic_save(path, lambda tmp: Path(tmp).write_bytes(data))


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Text version of :func:`atomic_write_bytes`."""
    atomic_write_bytes(path, text.encode())


def atomic_torch_save(path: str | os.PathLike, obj: Any, before_replace=None) -> None:
    """``torch.save`` atomically, the one writer of torch files (run checkpoints, saved agents, R_psi's
    training state); serialised in memory first, so a full disk is an OSError naming the file, not a torch
    one. ``before_replace``: as :func:`atomic_save`'s (a checkpoint rotates latest -> previous there)."""
    import io

    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_save(path, lambda tmp: Path(tmp).write_bytes(buf.getvalue()), before_replace=before_replace)


def verified_torch_load(path: str | os.PathLike) -> Any:
    """``torch.load`` (CPU) after checking the archive's CRCs: torch itself loads a garbled file silently.

    Raises ValueError (or what torch raises) when the file is torn, garbled or not a torch file."""
    import zipfile

    import torch

    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except zipfile.BadZipFile as err:
        raise ValueError(f"not a complete torch file ({err})") from err
    if bad is not None:
        raise ValueError(f"checksum mismatch in {bad}")
    return torch.load(path, map_location="cpu", weights_only=False)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()  # what open() would give a new file


def atomic_save(path: str | os.PathLike, writer, before_replace=None) -> None:
    """Call ``writer(tmp_path)`` then rename onto ``path`` (for savers that want a filename);
    ``before_replace()`` runs once the new file is complete, just before the rename.

    The file gets the mode ``open()`` would give it (the umask's), not mkstemp's 0600. An OS error
    (full disk, read-only, not a folder) becomes a :class:`StorageError` naming ``path``.
    """
    path = Path(path)
    tmp = None
    try:
        ensure_dir(path.parent)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
        os.chmod(tmp, _FILE_MODE)
        writer(tmp)
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        if before_replace is not None:
            before_replace()
        os.replace(tmp, path)
    except OSError as err:
        raise StorageError(os_error_message(err, path)) from err
    except Exception as err:
        if no_space(err):  # a writer's own error type for a full disk (safetensors: "os error 28")
            raise StorageError(os_error_message(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)), path)) from err
        raise
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


def no_space(err: BaseException) -> bool:
    """Whether ``err`` (or what caused it) is a full disk or quota, also when a library wrapped the OSError
    in its own exception type and kept only the text (``No space left on device (os error 28)``)."""
    seen: BaseException | None = err
    for _ in range(10):
        if seen is None:
            return False
        if isinstance(seen, OSError) and seen.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        text = str(seen).lower()
        if "no space left on device" in text or "os error 28" in text or "disk quota exceeded" in text:
            return True
        seen = seen.__cause__ or seen.__context__
    return False


def ensure_dir(path: str | os.PathLike) -> Path:
    """Create folder ``path`` (and its parents); a :class:`StorageError` naming it when that is impossible."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise StorageError(f"{path} is a file, not a folder; choose another path")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise StorageError(os_error_message(err, path)) from err
    return path


def clean_tmp_files(folder: str | os.PathLike) -> int:
    """Remove the leftovers of interrupted atomic writes under ``folder``; returns the count."""
    count = 0
    for tmp in Path(folder).rglob(".*.tmp"):
        tmp.unlink(missing_ok=True)
        count += 1
    return count


class JsonlWriter:
    """Append-only JSONL log; each line is flushed so a kill loses at most one record."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        ensure_dir(self.path.parent)
        try:
            self._fh = open(self.path, "a", buffering=1)
        except OSError as err:
            raise StorageError(os_error_message(err, self.path)) from err

    def write(self, record: dict[str, Any]) -> None:
        try:
            self._fh.write(json.dumps(record, default=_json_default) + "\n")
        except OSError as err:  # a full disk: name the log, not "a file"
            raise StorageError(os_error_message(err, self.path)) from err

    def close(self) -> None:
        self._fh.close()


def read_jsonl(path: str | os.PathLike) -> list[dict]:
    """Read a JSONL file, skipping a torn last line left by a kill (and any other unreadable line)."""
    records = []
    if not Path(path).exists():
        return records
    with open(path, errors="replace") as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return records


def truncate_jsonl(path: str | os.PathLike, key: str, last: float) -> None:
    """Keep only the records whose ``key`` is <= ``last`` (a resumed run drops what came after
    its checkpoint, so its logs have one timeline); rewrites the file atomically."""
    path = Path(path)
    if not path.exists():
        return
    kept = [r for r in read_jsonl(path) if r.get(key, last) <= last]
    atomic_write_text(path, "".join(json.dumps(r, default=_json_default) + "\n" for r in kept))


def _json_default(obj: Any) -> Any:
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj)}")


def seed_everything(seed: int) -> None:
    """Seed Python, NumPy and torch."""
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def resolve_device(name: str):
    """``auto`` -> cuda if available else cpu; anything else as torch spells it (a clear error when absent)."""
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError as err:
        raise ConfigError(f"device {name!r} is not a torch device ({err}); use auto, cpu, cuda or cuda:N") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {name!r} asked for but CUDA is not available here; use cpu or auto")
    return device
