"""Annotation: sample observation pairs from D_init, ask a VLM (or the oracle) which is more
interesting, and keep the labels in a per-job SQLite store that ``sensei distill`` reads."""

from sensei.annotate.annotators import Annotator, Answer, OracleAnnotator, Query
from sensei.annotate.job import AnnotationJob, JobSettings, open_job, run_job
from sensei.annotate.pairs import PairRef, index_steps, sample_pairs
from sensei.annotate.parse import canonical_label, parse_answer
from sensei.annotate.prompts import PromptTemplate, load_prompt
from sensei.annotate.store import LabelStore, job_path
from sensei.utils import make_module_callable

__all__ = ["AnnotationJob", "Annotator", "Answer", "JobSettings", "LabelStore", "OracleAnnotator", "PairRef",
           "PromptTemplate", "Query", "canonical_label", "index_steps", "job_path", "load_prompt", "open_job",
           "parse_answer", "run_job", "sample_pairs"]


make_module_callable(__name__, "sensei.phases:annotate")  # sensei.annotate(...) = sensei.phases.annotate
