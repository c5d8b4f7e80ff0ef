"""A job's watch on its replies: a model that does not answer in the prompt's format stops the job.

A model that answers in a sentence ("Image 2 is more interesting because ...") gives no label at all,
and without this every pair would end ``invalid``, paid for and silently. When more than half of the
first :data:`FIRST_ANSWERS` replies of a run give no answer (of a shorter run: most of all, see
:data:`SHORT_RUN_SHARE`), the job stops sending, the pairs those
replies closed are put back to pending (:meth:`sensei.labeling.store.LabelStore.reopen_unparseable`),
and the job ends with one line that shows a reply and the answer format the prompt asks for.
"""

from __future__ import annotations

from sensei.labeling.annotators import AnnotatorError, Answer
from sensei.labeling.parse import answer_format
from sensei.labeling.replies import one_line

#: The replies of a run the watch judges; it stops the job once more than half of them did not parse.
FIRST_ANSWERS = 20
#: A run with fewer replies than FIRST_ANSWERS is judged at its end, from this many replies on, and stops
#: only when more than SHORT_RUN_SHARE of them did not parse (a few replies are a noisy sample).
MIN_ANSWERS = 4
SHORT_RUN_SHARE = 0.75


class ParseWatch:
    """Counts the first replies of a run and whether they parsed."""

    def __init__(self, allowed: tuple[int, ...], prompt: str, model: str):
        self.allowed, self.prompt, self.model = allowed, prompt, model
        self.seen = 0
        self.unparseable: list[int] = []  # pair ids
        self.sample = ""

    def observe(self, pair_id: int, answer: Answer) -> None:
        """Count one reply (requests that failed are not replies)."""
        if answer.error is not None or self.seen >= FIRST_ANSWERS:
            return
        self.seen += 1
        if answer.answer is None:
            self.unparseable.append(pair_id)
            self.sample = self.sample or answer.raw

    @property
    def tripped(self) -> bool:
        """More than half of the first FIRST_ANSWERS replies did not parse (known before they all came)."""
        return 2 * len(self.unparseable) > FIRST_ANSWERS

    def failed(self) -> bool:
        """At the end of a run: tripped, or a short run whose replies mostly did not parse."""
        short = MIN_ANSWERS <= self.seen < FIRST_ANSWERS and len(self.unparseable) > SHORT_RUN_SHARE * self.seen
        return self.tripped or short

    def error(self, reopened: int) -> AnnotatorError:
        """The one line the job ends with."""
        return AnnotatorError(
            f"{len(self.unparseable)} of the first {self.seen} replies of {self.model} give no answer, e.g. "
            f"{one_line(self.sample)!r}; the prompt {self.prompt} asks for {answer_format(self.allowed)}",
            fix=f"make the model reply with that digit alone (another model, a stricter --prompt FILE, or more "
                f"--max-tokens when replies are cut off), then re-run the same command: the {reopened} pairs "
                "are asked again")
