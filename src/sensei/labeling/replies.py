"""What a chat-completions reply must hold to be an answer, and how much of a reply is kept.

A 200 reply is read only when its body is a JSON object with a non-empty ``choices`` list whose first
entry has a ``message`` with text ``content``. Anything else (``{"choices": []}``, a null or empty
content, a body that is not a chat completion at all) is a :class:`ProtocolFault`: the request failed,
it is retried like a 5xx, and its pair stays pending, so a re-run against a working server asks it
again. A reply that is a chat completion but whose text gives no answer is something else: the model
spoke, and the pair is *unparseable* (see :mod:`sensei.labeling.parse`).

Stored replies are capped at :data:`RAW_CAP` characters (:func:`cap_text`), the full length noted: a
server that sends megabytes per reply would otherwise grow the label store by as much.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

#: Characters of a reply kept in the label store (and of a context answer kept in its meta).
RAW_CAP = 4000


class ProtocolFault(ValueError):
    """A 200 reply with no chat completion to read (a server fault; retried)."""


@dataclass(frozen=True)
class Reply:
    """The text and token counts of one chat completion."""

    text: str
    prompt_tokens: int = 0
    completion_tokens: int = 0


def parse_reply(body: bytes) -> Reply:
    """The first choice's text and the usage of a chat-completions body; :class:`ProtocolFault` otherwise."""
    try:
        data = json.loads(body)
    except ValueError as err:  # json.JSONDecodeError, UnicodeDecodeError
        raise ProtocolFault(f"replied with malformed JSON ({str(err)[:120]})") from None
    if not isinstance(data, dict) or not isinstance(data.get("choices"), list):
        keys = sorted(data)[:6] if isinstance(data, dict) else type(data).__name__
        raise ProtocolFault(f"replied with a body that is not a chat completion (no 'choices' list: {keys})")
    if not data["choices"]:
        raise ProtocolFault("replied with an empty 'choices' list")
    first = data["choices"][0]
    message = first.get("message") if isinstance(first, dict) else None
    content = message.get("content") if isinstance(message, dict) else None
    if isinstance(content, list):  # content parts, as some servers send them
        content = "".join(p.get("text") or "" for p in content if isinstance(p, dict))
    if not isinstance(content, str) or not content.strip():
        finish = first.get("finish_reason") if isinstance(first, dict) else None
        why = f" (finish_reason {finish!r}{': raise --max-tokens' if finish == 'length' else ''})" if finish else ""
        raise ProtocolFault(f"replied with no message content{why}")
    usage = data.get("usage") if isinstance(data.get("usage"), dict) else {}
    return Reply(content, _count(usage.get("prompt_tokens")), _count(usage.get("completion_tokens")))


def _count(value: object) -> int:
    return int(value) if isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0 else 0


def cap_text(text: str, cap: int = RAW_CAP) -> str:
    """``text`` when it has at most ``cap`` characters, else its first ``cap`` with the full length noted."""
    if len(text) <= cap:
        return text
    return f"{text[:cap]} [... cut: {len(text):,} characters in all]"


def one_line(text: str, cap: int = 100) -> str:
    """``text`` on one line (whitespace runs as one space), cut to ``cap`` characters with an ellipsis."""
    flat = " ".join(text.split())
    return flat if len(flat) <= cap else flat[:cap - 1] + "…"
