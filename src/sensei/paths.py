"""Names of the files and folders inside a run folder (one place; everything else imports them).

A training-type run folder (collect / train / explore / finetune)::

    config.yaml  run.json  checkpoints/latest.pt  replay/<stream>/<seq>.npz
    metrics.jsonl  episodes.jsonl  tb/  annotations/<job>/labels.sqlite  motif/

A pipeline folder::

    pipeline.json  collect/  motif/  explore/<method>-s<seed>/  finetune/<method>-s<seed>/  report/
"""

from __future__ import annotations

from pathlib import Path

CONFIG = "config.yaml"
RUN_INFO = "run.json"
CHECKPOINT = Path("checkpoints") / "latest.pt"
REPLAY = "replay"
METRICS = "metrics.jsonl"
EPISODES = "episodes.jsonl"
TENSORBOARD = "tb"
ANNOTATIONS = "annotations"
LABELS = "labels.sqlite"
MOTIF = "motif"
MOTIF_GEN2 = "motif-gen2"
REPORT = "report"
PIPELINE_STATE = "pipeline.json"
REANNOTATE_STATE = "reannotate.json"
