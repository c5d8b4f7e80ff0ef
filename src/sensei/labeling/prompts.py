"""Prompt templates (the paper's Suppl. "VLM prompting", verbatim) and conversation building.

A template is a YAML file (``prompts/<name>.yaml`` ships the paper's four; a user may pass a
path to their own YAML with the same keys, or a ``.txt`` file holding a single-turn pair text):

* ``pair``: the text shown with the two images (may contain ``{inventory}``);
* ``answers``: the allowed one-word answers, e.g. ``[0, 1, 2, 3]`` or binary ``[0, 1]``;
* ``context`` (optional, multi-turn): ``question`` asked once per job, with one dataset image
  when ``image`` is true; ``samples`` answers are generated and each pair gets one in context;
* ``inventory`` (optional): the four sentences ``first/second/both/none`` chosen by the
  pair's item flags ``vector[flag_index] > 0.5``.

A conversation is a list of :class:`Message`; a message's parts are text or HxWx3 uint8 images.
"""

from __future__ import annotations

import hashlib
import random
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Union

import numpy as np
import yaml

from sensei.errors import ConfigError

BUILTIN_PROMPTS = ("robodesk", "general", "minihack", "pokemon")

Part = Union[str, np.ndarray]


@dataclass
class Message:
    """One chat turn: ``role`` is user or assistant; ``parts`` are text and images in order."""

    role: str
    parts: list[Part]


@dataclass(frozen=True)
class ContextSpec:
    """The first turn of a multi-turn template, generated once per job."""

    question: str
    image: bool
    samples: int
    expected_completion_tokens: int


@dataclass(frozen=True)
class Inventory:
    """The MiniHack inventory sentences, chosen by the two item flags in presentation order."""

    flag_index: int
    first: str
    second: str
    both: str
    none: str

    def sentence(self, flag_first: bool, flag_second: bool) -> str:
        """The sentence for the flags of the image shown first and second."""
        if flag_first and flag_second:
            return self.both
        if flag_first:
            return self.first
        if flag_second:
            return self.second
        return self.none


@dataclass(frozen=True)
class PromptTemplate:
    """A loaded template; ``version`` is a content hash, so an edited file is a new version."""

    name: str
    pair: str
    answers: tuple[int, ...]
    version: str
    expected_completion_tokens: int = 2
    context: ContextSpec | None = None
    inventory: Inventory | None = None
    source: str = field(default="", compare=False)

    def pair_text(self, flags: tuple[bool, bool] | None = None) -> str:
        """The pair prompt, with the inventory sentence filled in from presented-order flags."""
        if self.inventory is None:
            return self.pair
        if flags is None:
            raise ConfigError(f"prompt {self.name!r} needs the item flags of both steps (chunk 'vector')")
        return self.pair.replace("{inventory}", self.inventory.sentence(*flags))

    def context_messages(self, image: np.ndarray | None = None) -> list[Message]:
        """The first-turn question (with its image when the template asks for one)."""
        assert self.context is not None
        parts: list[Part] = [self.context.question]
        if self.context.image:
            if image is None:
                raise ConfigError(f"prompt {self.name!r} shows one dataset image in its first turn")
            parts.append(image)
        return [Message("user", parts)]

    def conversation(self, images: tuple[np.ndarray, np.ndarray], *, context_answer: str | None = None,
                     context_image: np.ndarray | None = None,
                     flags: tuple[bool, bool] | None = None) -> list[Message]:
        """The full chat for one pair: [context question, its answer,] pair text + two images."""
        messages: list[Message] = []
        if self.context is not None:
            if context_answer is None:
                raise ConfigError(f"prompt {self.name!r} is multi-turn: generate its context first")
            messages += self.context_messages(context_image)
            messages.append(Message("assistant", [context_answer]))
        messages.append(Message("user", [self.pair_text(flags), images[0], images[1]]))
        return messages


def pick_context(answers: list[str], pair_id: int, seed: int) -> str:
    """The context answer pair ``pair_id`` gets: uniform over ``answers``, reproducible per pair."""
    return answers[random.Random(f"{seed}:{pair_id}").randrange(len(answers))]


def load_prompt(name_or_path: str) -> PromptTemplate:
    """A built-in template by name, or a user's YAML / plain-text prompt file."""
    if name_or_path in BUILTIN_PROMPTS:
        text = resources.files("sensei.labeling").joinpath(f"prompts/{name_or_path}.yaml").read_text()
        return _parse_template(text, name_or_path, source=f"builtin:{name_or_path}")
    path = Path(name_or_path)
    if not path.exists():
        raise ConfigError(f"unknown prompt {name_or_path!r}: use one of {', '.join(BUILTIN_PROMPTS)} "
                          "or the path of a .yaml/.txt prompt file")
    text = path.read_text()
    if path.suffix == ".txt":
        return _parse_template(yaml.safe_dump({"name": path.stem, "pair": text.strip()}), path.stem,
                               source=str(path))
    return _parse_template(text, path.stem, source=str(path))


def default_prompt(env_id: str) -> str:
    """The paper's prompt for an env family; the zero-knowledge ``general`` one otherwise."""
    family = env_id.split(":", 1)[0]
    return family if family in ("robodesk", "minihack", "pokemon") else "general"


def _parse_template(text: str, default_name: str, source: str) -> PromptTemplate:
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"prompt file {source} is not valid YAML: {err}") from err
    if not isinstance(data, dict) or not isinstance(data.get("pair"), str):
        raise ConfigError(f"prompt file {source} needs a 'pair' text (see sensei/labeling/prompts/*.yaml)")
    answers = tuple(int(a) for a in data.get("answers", (0, 1, 2, 3)))
    if not set(answers) <= {0, 1, 2, 3} or not {0, 1} <= set(answers):
        raise ConfigError(f"prompt file {source}: answers must include 0 and 1 and lie in 0..3, got {answers}")
    context = None
    if data.get("context"):
        ctx = data["context"]
        context = ContextSpec(question=str(ctx["question"]), image=bool(ctx.get("image", True)),
                              samples=int(ctx.get("samples", 1)),
                              expected_completion_tokens=int(ctx.get("expected_completion_tokens", 300)))
    inventory = None
    if data.get("inventory"):
        inv = data["inventory"]
        inventory = Inventory(int(inv.get("flag_index", 0)), inv["first"], inv["second"], inv["both"],
                              inv["none"])
        if "{inventory}" not in data["pair"]:
            raise ConfigError(f"prompt file {source} defines inventory sentences but its pair text "
                              "has no {inventory} placeholder")
    version = hashlib.sha256(text.encode()).hexdigest()[:12]
    return PromptTemplate(name=str(data.get("name", default_name)), pair=data["pair"], answers=answers,
                          version=version,
                          expected_completion_tokens=int(data.get("expected_completion_tokens", 2)),
                          context=context, inventory=inventory, source=source)
