"""What R_psi was distilled from, read from its folder's metadata without loading the model (torch-free)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from sensei.errors import SenseiError
from sensei.paths import MOTIF_METADATA_FILE


def label_stores(folder: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The label stores the reward model in ``folder`` was trained on, as ``sensei distill`` recorded them
    (each: ``path``, ``annotator``, ``model``, ``models`` per view, ``prompt``, ``view``, counts)."""
    path = Path(folder) / MOTIF_METADATA_FILE
    try:
        stores = json.loads(path.read_text())["label_source"]["stores"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise SenseiError(f"{path} names no label stores ({type(err).__name__}: {err})",
                          fix="pass a reward model folder written by `sensei distill`") from err
    if not stores:
        raise SenseiError(f"{path} names no label stores", fix="pass a reward model folder written by `sensei distill`")
    return list(stores)
