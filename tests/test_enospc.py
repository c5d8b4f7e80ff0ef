"""A full disk under each of the remaining writers (issue 34, item 14) is one StorageError line naming the file.

The safetensors export, JSONL logs and plots are tested in test_issue34_messages.py; here run checkpoints,
replay chunks, videos and the SQLite label store, with ENOSPC forced where the bytes are written.
"""

import errno
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from sensei.errors import StorageError

FULL = OSError(errno.ENOSPC, "No space left on device")


@pytest.fixture
def full_disk(monkeypatch):
    """Every Path.write_bytes (what the atomic writers call on their temporary file) hits a full disk."""

    def write_bytes(self, data):
        raise FULL

    monkeypatch.setattr(Path, "write_bytes", write_bytes)


def _one_line(err: pytest.ExceptionInfo, name: str) -> None:
    text = str(err.value)
    assert "\n" not in text and name in text and "no space left" in text and "Traceback" not in text


def test_a_checkpoint_on_a_full_disk_names_it_and_keeps_the_old_one(tmp_path, full_disk):
    from sensei.rundir import RunFolder

    folder = RunFolder(tmp_path / "run")
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    (tmp_path / "run" / "checkpoints" / "latest.pt").write_text("old")  # Path.write_text is not patched
    with pytest.raises(StorageError) as err:
        folder.write_checkpoint({"counters": {"env_steps": 1}})
    _one_line(err, "latest.pt")
    assert (tmp_path / "run" / "checkpoints" / "latest.pt").read_text() == "old"  # nothing half-written
    assert not list((tmp_path / "run" / "checkpoints").glob(".*.tmp"))


def test_a_replay_chunk_on_a_full_disk_names_it(tmp_path, full_disk):
    from sensei.data.chunks import save_chunk

    with pytest.raises(StorageError) as err:
        save_chunk(tmp_path / "replay" / "s0" / "000000.npz", {"is_first": np.zeros(4, bool)})
    _one_line(err, "000000.npz")


def test_a_video_on_a_full_disk_names_it(tmp_path, full_disk):
    pytest.importorskip("imageio")
    from sensei.report.video import write_video

    with pytest.raises(StorageError) as err:
        write_video(np.zeros((3, 16, 16, 3), np.uint8), tmp_path / "episode.gif")
    _one_line(err, "episode")


def test_a_label_store_on_a_full_disk_names_it(tmp_path, monkeypatch):
    from sensei.labeling import store as store_module

    path = tmp_path / "labels.sqlite"
    with store_module.LabelStore(path) as store:
        real = store.db

        class FullConnection:  # SQLite reports a full disk as SQLITE_FULL on the write
            in_transaction = False

            def execute(self, sql, *args):
                if sql.startswith("BEGIN"):
                    raise sqlite3.OperationalError("database or disk is full")
                return real.execute(sql, *args)

            def __getattr__(self, name):
                return getattr(real, name)

        store.db = FullConnection()
        with pytest.raises(StorageError) as err:
            store.set_meta({"model": "x"})
        store.db = real
    _one_line(err, "labels.sqlite")
