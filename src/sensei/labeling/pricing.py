"""Token prices, token estimates and the ``--dry-run`` forecast of a job's cost.

Prices are USD per 1M tokens (input, output). The built-in table is a snapshot of OpenAI's list
prices and will age: pass ``--prices FILE`` (YAML or JSON ``{model: {input: x, output: y}}``)
to correct or extend it. Models not in the table (local servers) cost 0.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from sensei.errors import ConfigError
from sensei.labeling.prompts import PromptTemplate

DEFAULT_PRICES: dict[str, tuple[float, float]] = {
    "gpt-4o": (2.5, 10.0),
    "gpt-4o-2024-05-13": (5.0, 15.0),
    "gpt-4o-2024-08-06": (2.5, 10.0),
    "gpt-4o-2024-11-20": (2.5, 10.0),
    "gpt-4o-mini": (0.15, 0.6),
    "gpt-4-turbo": (10.0, 30.0),
    "gpt-4-turbo-2024-04-09": (10.0, 30.0),
    "gpt-4.1": (2.0, 8.0),
    "gpt-4.1-mini": (0.4, 1.6),
    "gpt-4.1-nano": (0.1, 0.4),
}

# Chat formatting overhead per message, and the rough characters per text token.
TOKENS_PER_MESSAGE = 4
CHARS_PER_TOKEN = 4


@dataclass(frozen=True)
class PriceTable:
    """USD per 1M input and output tokens, per model id."""

    prices: dict[str, tuple[float, float]]

    def cost(self, model: str, prompt_tokens: int, completion_tokens: int) -> float:
        """The USD cost of one request; 0 for models not in the table."""
        price_in, price_out = self.lookup(model)
        return (prompt_tokens * price_in + completion_tokens * price_out) / 1e6

    def lookup(self, model: str) -> tuple[float, float]:
        """The (input, output) price of ``model``, falling back to its undated family name."""
        key = self._key(model)
        return self.prices[key] if key is not None else (0.0, 0.0)

    def known(self, model: str) -> bool:
        """Whether ``model`` has a price (else its cost is counted as 0)."""
        return self._key(model) is not None

    def _key(self, model: str) -> str | None:
        family = model.rsplit("-20", 1)[0]  # gpt-4o-2099-01-01 -> gpt-4o
        return model if model in self.prices else family if family in self.prices else None


def load_prices(path: str | None = None) -> PriceTable:
    """The built-in price table, updated from a YAML/JSON file when ``path`` is given."""
    prices = dict(DEFAULT_PRICES)
    if path:
        try:
            text = Path(path).read_text()
            data = json.loads(text) if path.endswith(".json") else yaml.safe_load(text)
            for model, entry in (data or {}).items():
                prices[str(model)] = (float(entry["input"]), float(entry["output"]))
        except (OSError, ValueError, KeyError, TypeError, yaml.YAMLError) as err:
            raise ConfigError(f"price file {path}: {err}; "
                              "expected {model: {input: USD/1M, output: USD/1M}}") from err
    return PriceTable(prices)


def image_tokens(height: int, width: int, detail: str) -> int:
    """OpenAI's documented image token count: 85 at low detail; 85 + 170 per 512px tile at high.

    At high detail the image is scaled (never up) to fit 2048x2048, then its shorter side to 768.
    """
    if detail == "low":
        return 85
    scale = min(1.0, 2048 / max(height, width))
    h, w = height * scale, width * scale
    scale = min(1.0, 768 / min(h, w))
    h, w = h * scale, w * scale
    return 85 + 170 * math.ceil(h / 512) * math.ceil(w / 512)


def text_tokens(text: str) -> int:
    """A rough token count of ``text`` (characters / 4), for estimates only."""
    return max(1, math.ceil(len(text) / CHARS_PER_TOKEN))


@dataclass
class Estimate:
    """The dry-run forecast of a job's remaining work."""

    pairs: int
    requests: int
    prompt_tokens: int
    completion_tokens: int
    cost: float
    priced: bool  # every model has a price (else the unpriced ones count as 0)
    cost_by_model: dict[str, float] = field(default_factory=dict)


def estimate(pairs: int, models: Mapping[str, str], prompt: PromptTemplate | None, prices: PriceTable,
             detail: str, max_tokens: int, frame_size: tuple[int, int] = (224, 224),
             context_done: bool = False) -> Estimate:
    """Forecast tokens and cost of labelling ``pairs`` pairs: one request per view, each view's model.

    ``models`` maps each view to its model id, in view order; the first view's model also answers
    a multi-turn prompt's context question, unless ``context_done``.
    """
    requests = pairs * len(models)
    if prompt is None or requests == 0:
        return Estimate(pairs, requests, 0, 0, 0.0, priced=False)
    per_image = image_tokens(*frame_size, detail)
    prompt_tokens = TOKENS_PER_MESSAGE + text_tokens(prompt.pair) + 2 * per_image
    completion = min(prompt.expected_completion_tokens, max_tokens)
    context_prompt = context_completion = 0
    if prompt.context is not None:
        question = (TOKENS_PER_MESSAGE + text_tokens(prompt.context.question)
                    + (per_image if prompt.context.image else 0))
        # Every pair carries the question and one generated answer in its context.
        prompt_tokens += question + TOKENS_PER_MESSAGE + prompt.context.expected_completion_tokens
        if not context_done:
            context_prompt = prompt.context.samples * question
            context_completion = prompt.context.samples * prompt.context.expected_completion_tokens
    by_model: dict[str, float] = {}
    for number, model in enumerate(models.values()):
        view_prompt = pairs * prompt_tokens + (context_prompt if number == 0 else 0)
        view_completion = pairs * completion + (context_completion if number == 0 else 0)
        by_model[model] = by_model.get(model, 0.0) + prices.cost(model, view_prompt, view_completion)
    return Estimate(pairs, requests, requests * prompt_tokens + context_prompt,
                    requests * completion + context_completion, sum(by_model.values()),
                    all(prices.known(m) for m in by_model), by_model)
