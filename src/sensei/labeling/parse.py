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
