"""Annotation: sample observation pairs from D_init, ask a VLM (or the oracle) which is more
interesting, and keep the labels in a per-job SQLite store that ``sensei distill`` reads."""

from sensei.lazy import lazy_getattr

# Imported on first use (the CLI's --help loads none of them).
_NAMES = {"Annotator": "annotators", "Answer": "annotators", "OracleAnnotator": "annotators", "Query": "annotators",
          "AnnotationJob": "job", "JobSettings": "job", "open_job": "job", "run_job": "job",
          "PairRef": "pairs", "index_steps": "pairs", "sample_pairs": "pairs",
          "canonical_label": "parse", "parse_answer": "parse", "PromptTemplate": "prompts", "load_prompt": "prompts",
          "LabelStore": "store"}
__getattr__ = lazy_getattr(__name__, {name: f"sensei.labeling.{module}" for name, module in _NAMES.items()})

__all__ = ["AnnotationJob", "Annotator", "Answer", "JobSettings", "LabelStore", "OracleAnnotator", "PairRef",
           "PromptTemplate", "Query", "canonical_label", "index_steps", "load_prompt", "open_job",
           "parse_answer", "run_job", "sample_pairs"]

