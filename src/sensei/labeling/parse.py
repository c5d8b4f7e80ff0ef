"""Strict parsing of the VLM's one-word answer.

The prompts ask for "maximum one word". An answer is accepted when the whole reply is that
word (``"1"``, ``"**1**"``, ``"1."``), or when the reply reasons first ("Think it through")
and its last line is the answer (``"Answer: 1"``, ``"Final answer: **1**"``). A digit inside a
sentence ("image 1 shows more than image 0") is never read as an answer: such replies are
unparseable and end as label 3 with their raw text kept.
"""

from __future__ import annotations

import re

# The answer word, optionally wrapped in markdown emphasis, quotes, brackets or followed by a full stop.
_WORD = r"[\s*_`'\"(\[]*(?P<digit>[0-9])[\s*_`'\")\].!]*"
_WHOLE = re.compile(rf"^{_WORD}$")
_LAST_LINE = re.compile(rf"^[\s*_#>]*(?:final\s+)?answer[\s*_]*[:=\-]?{_WORD}$", re.IGNORECASE)


def parse_answer(text: str | None, allowed: tuple[int, ...] = (0, 1, 2, 3)) -> int | None:
    """The answer in ``allowed`` that ``text`` gives, or None when it gives none unambiguously."""
    if not text:
        return None
    match = _WHOLE.match(text)
    if match is None:
        lines = [line for line in text.splitlines() if line.strip()]
        if not lines:
            return None
        match = _WHOLE.match(lines[-1]) or _LAST_LINE.match(lines[-1])
        if match is None:
            return None
    digit = int(match.group("digit"))
    return digit if digit in allowed else None


def canonical_label(answer: int, swapped: bool) -> int:
    """Undo the presentation order: an answer about the first image shown becomes one about a or b."""
    if swapped and answer in (0, 1):
        return 1 - answer
    return answer


def final_label(collected: dict[str, int | None], views: tuple[str, ...],
                swapped: bool) -> tuple[str, int] | None:
    """(status, canonical label) of a pair once its views' answers decide it (invalid: one did not parse, or
    they disagree), None while views are missing; ``collected``: view -> answer as presented (None: unparseable)."""
    if any(answer is None for answer in collected.values()):
        return "invalid", 3
    if any(view not in collected for view in views):
        return None
    answers = {collected[view] for view in views}
    if len(answers) > 1:
        return "invalid", 3
    return "done", canonical_label(answers.pop(), swapped)


#: What each answer means, as the prompts put it.
ANSWER_MEANINGS = {0: "the first image", 1: "the second image", 2: "both", 3: "no clue"}


def answer_format(allowed: tuple[int, ...] = (0, 1, 2, 3)) -> str:
    """The reply the prompts ask for, in words: ``"one digit: 0 (the first image), 1 (...) ..."``."""
    return "one digit: " + ", ".join(f"{a} ({ANSWER_MEANINGS.get(a, 'answer')})" for a in allowed)
