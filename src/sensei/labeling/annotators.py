"""The annotator interface: one query (a pair shown in some order, from one view) -> one answer.

Every annotator (``openai``, ``oracle``, ``transformers``) implements :class:`Annotator`. The
answer is *as presented*: 0 = the image shown first is more interesting, 1 = the second,
2 = both/equal, 3 = no clue; None when the reply could not be parsed (label 3, raw kept).
Undoing the presentation order is the job's business (:func:`sensei.labeling.parse.canonical_label`).
"""

from __future__ import annotations

import abc
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from sensei.errors import ConfigError, SenseiError
from sensei.labeling.prompts import Message


class AnnotatorError(SenseiError):
    """A failure retrying cannot fix (bad credentials, unknown model, a rejected request)."""


@dataclass
class Query:
    """One request: a pair in presentation order, seen from one view."""

    pair_id: int
    view: str
    images: tuple[np.ndarray, np.ndarray]  # (H, W, 3) uint8 each, first shown first
    oracle_scores: tuple[float, float]  # privileged; only the oracle annotator reads them
    conversation: list[Message] | None  # None for annotators that do not read a prompt
    answers: tuple[int, ...] = (0, 1, 2, 3)


@dataclass
class Answer:
    """What an annotator said, with its accounting; ``error`` set means no usable reply."""

    answer: int | None
    raw: str
    prompt_tokens: int = 0
    completion_tokens: int = 0
    cost: float = 0.0
    attempts: int = 1
    error: str | None = None
    started: float = 0.0
    finished: float = 0.0

    @property
    def label(self) -> int:
        """The as-presented label: the parsed answer, or 3 when unparseable."""
        return 3 if self.answer is None else self.answer


@dataclass
class Completion:
    """A free-text reply (the first turn of a multi-turn prompt)."""

    text: str
    prompt_tokens: int = 0
    completion_tokens: int = 0
    cost: float = 0.0


class Annotator(abc.ABC):
    """Answers queries; async so that remote annotators can have many requests in flight."""

    #: The annotator's name as stored in the label store's meta.
    name: str = ""
    #: Whether queries need a conversation (a prompt); the oracle does not.
    uses_prompt: bool = True
    #: Called with why, each time a request is retried (the job shows it on the progress line).
    on_retry: Callable[[str], None] | None = None

    @property
    def model(self) -> str:
        """The model id recorded with the labels."""
        return self.name

    @abc.abstractmethod
    async def annotate(self, query: Query) -> Answer:
        """Answer one query."""

    async def complete(self, messages: list[Message]) -> Completion:
        """A free-text reply to ``messages`` (for multi-turn prompts)."""
        raise AnnotatorError(f"the {self.name} annotator cannot answer multi-turn context questions")

    async def aclose(self) -> None:  # noqa: B027 - optional hook: most annotators hold nothing to release
        """Release connections or models."""


class OracleAnnotator(Annotator):
    """The privileged oracle (paper Suppl. "Oracle for Interestingness"): compares oracle scores.

    Scores within ``margin`` of each other are a tie (answer 2, "both"); otherwise the step with
    the higher score is the more interesting one.
    """

    name = "oracle"
    uses_prompt = False

    def __init__(self, margin: float = 0.0):
        self.margin = margin

    async def annotate(self, query: Query) -> Answer:
        started = time.time()
        first, second = query.oracle_scores
        if np.isnan(first) or np.isnan(second):
            raise AnnotatorError("the oracle annotator needs oracle_score in the replay chunks")
        if abs(first - second) <= self.margin:
            answer = 2
        else:
            answer = 0 if first > second else 1
        if answer not in query.answers:  # binary prompts have no "both"
            answer = 0 if first >= second else 1
        return Answer(answer, f"oracle {first:.6g} vs {second:.6g}", started=started, finished=time.time())


#: One annotator for every view, or one per view (view -> annotator).
Annotators = Annotator | Mapping[str, Annotator]


def parse_models(text: str, views: tuple[str, ...]) -> dict[str, str]:
    """``--model``: one model id for every view, or ``VIEW=MODEL,...`` naming each view once."""
    if "=" not in text:
        return {view: text.strip() for view in views}
    models: dict[str, str] = {}
    for item in (part.strip() for part in text.split(",") if part.strip()):
        view, sep, model = (s.strip() for s in item.partition("="))
        if not sep or not view or not model or view in models:
            raise ConfigError(f"--model {text!r}: write one model id, or VIEW=MODEL pairs naming each view "
                              f"once, e.g. {','.join(f'{v}=gpt-4o' for v in views)}")
        models[view] = model
    return _check_views(models, views, "--model")


def view_annotators(annotator: Annotators, views: tuple[str, ...]) -> dict[str, Annotator]:
    """The annotator of each view: the one given for all, or a mapping that names each view."""
    if isinstance(annotator, Annotator):
        return {view: annotator for view in views}
    return _check_views(dict(annotator), views, "the annotators")


def _check_views(per_view: dict, views: tuple[str, ...], what: str) -> dict:
    missing = [v for v in views if v not in per_view]
    extra = [v for v in per_view if v not in views]
    if missing or extra:
        problems = ([f"no entry for {missing}"] if missing else []) + ([f"{extra} not in --views"] if extra else [])
        raise ConfigError(f"{what} must name each of the views {list(views)} once: {'; '.join(problems)}")
    return {view: per_view[view] for view in views}


def per_view_text(values: Mapping[str, str]) -> str:
    """One value when every view shares it, else ``VIEW=VALUE,...`` (a valid ``--model`` argument)."""
    distinct = set(values.values())
    return distinct.pop() if len(distinct) == 1 else ",".join(f"{k}={v}" for k, v in values.items())
