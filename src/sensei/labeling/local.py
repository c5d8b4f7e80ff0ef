"""Annotation with a local VLM through Hugging Face ``transformers`` (``pip install 'sensei[local]'``).

For users without an API: any image-text-to-text model saved in a folder (LLaVA, Qwen2-VL,
Idefics, ...) whose processor has a chat template. Generation runs in a worker thread, one
query at a time, so the event loop keeps writing labels while the model works.
"""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path

import numpy as np

from sensei.errors import ConfigError
from sensei.labeling.annotators import Annotator, AnnotatorError, Answer, Completion, Query
from sensei.labeling.parse import parse_answer
from sensei.labeling.prompts import Message


def to_hf_messages(messages: list[Message]) -> tuple[list[dict], list[np.ndarray]]:
    """Our conversation as transformers chat messages, and its images in order."""
    out, images = [], []
    for message in messages:
        content = []
        for part in message.parts:
            if isinstance(part, str):
                content.append({"type": "text", "text": part})
            else:
                content.append({"type": "image"})
                images.append(part)
        out.append({"role": message.role, "content": content})
    return out, images


class TransformersAnnotator(Annotator):
    """A local VLM loaded with ``AutoModelForImageTextToText`` from ``model_path``."""

    name = "transformers"

    def __init__(self, model_path: str, *, device: str = "auto", max_new_tokens: int = 16,
                 temperature: float = 0.2, context_max_new_tokens: int = 512):
        try:
            import torch
            from transformers import AutoModelForImageTextToText, AutoProcessor
        except ImportError as err:
            raise ConfigError("the transformers annotator needs transformers: pip install 'sensei[local]'") from err
        if not Path(model_path).is_dir():
            raise ConfigError(f"--model-path {model_path} is not a folder with a saved transformers model")
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        self._torch = torch
        self.model_path = model_path
        self.device = device
        self.max_new_tokens = max_new_tokens
        self.context_max_new_tokens = context_max_new_tokens
        self.temperature = temperature
        self.processor = AutoProcessor.from_pretrained(model_path)
        if getattr(self.processor, "chat_template", None) is None:
            raise ConfigError(f"the processor in {model_path} has no chat template; save one with the model")
        self.network = AutoModelForImageTextToText.from_pretrained(model_path).to(device).eval()
        self._lock = threading.Lock()

    @property
    def model(self) -> str:
        return Path(self.model_path).name

    async def annotate(self, query: Query) -> Answer:
        if query.conversation is None:
            raise AnnotatorError("the transformers annotator needs a prompt conversation")
        started = time.time()
        raw, prompt_tokens, completion_tokens = await asyncio.to_thread(
            self._generate, query.conversation, self.max_new_tokens)
        return Answer(parse_answer(raw, query.answers), raw, prompt_tokens, completion_tokens,
                      started=started, finished=time.time())

    async def complete(self, messages: list[Message]) -> Completion:
        text, prompt_tokens, completion_tokens = await asyncio.to_thread(
            self._generate, messages, self.context_max_new_tokens)
        return Completion(text, prompt_tokens, completion_tokens)

    def _generate(self, messages: list[Message], max_new_tokens: int) -> tuple[str, int, int]:
        from PIL import Image

        chat, images = to_hf_messages(messages)
        text = self.processor.apply_chat_template(chat, add_generation_prompt=True, tokenize=False)
        inputs = self.processor(text=text, images=[Image.fromarray(im) for im in images] or None,
                                return_tensors="pt").to(self.device)
        sampling = dict(do_sample=True, temperature=self.temperature) if self.temperature > 0 else dict(do_sample=False)
        with self._lock, self._torch.inference_mode():
            output = self.network.generate(**inputs, max_new_tokens=max_new_tokens, **sampling)
        prompt_len = inputs["input_ids"].shape[1]
        new_tokens = output[0, prompt_len:]  # (completion_tokens,)
        reply = self.processor.batch_decode(new_tokens[None], skip_special_tokens=True)[0]
        return reply.strip(), int(prompt_len), int(new_tokens.shape[0])
