"""The names of the files and folders in a run folder, and of a pipeline's folders: one place.

A run folder (``sensei collect`` / ``explore`` / ``finetune`` / ``train``; :class:`sensei.rundir.RunFolder`)::

    config.yaml                        CONFIG_FILE: the resolved config
    run.json                           RUN_INFO_FILE: what kind of run this is (its manifest)
    replay/<stream>/<seq>.npz          REPLAY_DIR: the steps (layout in sensei.data.chunks)
    checkpoints/latest.pt              CHECKPOINT_FILE: agent, optimisers, counters, RNG, chunks counted
    checkpoints/previous.pt            PREVIOUS_CHECKPOINT_FILE: the one before (a fallback)
    metrics.jsonl                      METRICS_FILE: one record per log interval
    episodes.jsonl                     EPISODES_FILE: one record per finished episode
    tb/                                TB_DIR: TensorBoard events
    wandb.json                         WANDB_ID_FILE: the W&B run id (run.logger=wandb), resumed with the run
    .lock                              LOCK_FILE: who holds the folder (sensei.guard)
    annotations/<job>/labels.sqlite    ANNOTATIONS_DIR, LABELS_FILE: one label store per job
    motif/                             MOTIF_DIR: the reward model R_psi (``sensei distill``)
    motif-gen2/                        MOTIF_GEN2_DIR: generation 2's R_psi (``sensei reannotate``)
    relabel.json                       RELABEL_MANIFEST_FILE: chunks scored by which R_psi
    reannotate.json                    REANNOTATE_STATE_FILE: generation 2's finished stages
    eval/<policy>/eval.json            EVAL_DIR, EVAL_FILE: ``sensei eval`` output
    plots/                             PLOTS_DIR: ``sensei plot-reward`` output
    report/report.md                   REPORT_DIR, REPORT_FILE: ``sensei report`` output
    quarantine/                        QUARANTINE_DIR: unreadable files moved aside by ``sensei doctor --fix``
    finetune-<task>[-scratch]/         finetune_dir_name(): ``sensei finetune``'s default output

A reward-model folder holds MOTIF_WEIGHTS_FILE and MOTIF_METADATA_FILE, and while it is trained
MOTIF_SPLIT_FILE (train/validation pairs), MOTIF_STATE_FILE (what a resumed training needs) and
METRICS_FILE. A pipeline folder (``sensei pipeline``) holds PIPELINE_STATE_FILE and the run folders
COLLECT_DIR, MOTIF_DIR, EXPLORE_DIR/<method>-s<seed>, FINETUNE_DIR/<method>-s<seed> (method_dir_name())
and REPORT_DIR/REPORT_FILE.

Every name is relative; join it to the folder (``run_dir / CONFIG_FILE``). The names only: what
turns a folder into paths (a job's label store, every label store) is in :mod:`sensei.rundir`.
"""

from __future__ import annotations

CONFIG_FILE = "config.yaml"
RUN_INFO_FILE = "run.json"
REPLAY_DIR = "replay"
CHECKPOINT_FILE = "checkpoints/latest.pt"
PREVIOUS_CHECKPOINT_FILE = "checkpoints/previous.pt"
METRICS_FILE = "metrics.jsonl"
EPISODES_FILE = "episodes.jsonl"
TB_DIR = "tb"
WANDB_ID_FILE = "wandb.json"
LOCK_FILE = ".lock"
ANNOTATIONS_DIR = "annotations"
LABELS_FILE = "labels.sqlite"
MOTIF_DIR = "motif"
MOTIF_GEN2_DIR = "motif-gen2"
RELABEL_MANIFEST_FILE = "relabel.json"
REANNOTATE_STATE_FILE = "reannotate.json"
EVAL_DIR = "eval"
EVAL_FILE = "eval.json"
PLOTS_DIR = "plots"
QUARANTINE_DIR = "quarantine"

MOTIF_WEIGHTS_FILE = "model.safetensors"
MOTIF_METADATA_FILE = "metadata.json"
MOTIF_SPLIT_FILE = "split.json"
MOTIF_STATE_FILE = "state.pt"

PIPELINE_STATE_FILE = "pipeline.json"
COLLECT_DIR = "collect"
EXPLORE_DIR = "explore"
FINETUNE_DIR = "finetune"
REPORT_DIR = "report"
REPORT_FILE = "report.md"


def finetune_dir_name(task: str, scratch: bool = False) -> str:
    """The default folder name, inside the explored run, of a finetune run on ``task``."""
    return f"finetune-{task}{'-scratch' if scratch else ''}"


def method_dir_name(method: str, seed: int) -> str:
    """The run folder name of ``method`` with ``seed`` under a pipeline's or an experiment's
    EXPLORE_DIR / FINETUNE_DIR."""
    return f"{method}-s{seed}"
