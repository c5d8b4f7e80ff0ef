"""Annotation through any OpenAI-compatible chat endpoint with image input.

Works with the OpenAI API (GPT-4o), vLLM, Ollama, llama.cpp server and others that speak
``/v1/chat/completions`` with ``image_url`` parts. Images go as base64 PNG (lossless, the
default) or JPEG data URLs; each distinct frame is encoded once (a content-keyed cache, so a frame
shared by several pairs or a multi-turn prompt's context image is not re-encoded) in a thread pool,
so the event loop that keeps the requests in flight never waits on an encoder. The API key is read
from an environment variable and is never logged or stored.

The SDK's own retries are switched off so that every attempt is counted here: 408, 409, 429,
5xx, timeouts and connection errors are retried with exponential backoff and jitter (honouring
``Retry-After``), and so is a 200 that holds no chat completion (malformed JSON, ``{"choices": []}``, no
message content: :mod:`sensei.labeling.replies`); other HTTP errors stop the job with the server's
message, and a base URL that is not http(s) fails before any request. A connection error is recorded as
the URL and the reason ("connection refused"), and every retry is reported to ``on_retry`` (the progress
line shows it). The key's value is registered with :func:`sensei.errors.redact`, so a server that echoes
it never gets it printed or stored. ``api_key_env="none"`` sends no key (a local server without keys).
"""

from __future__ import annotations

import asyncio
import base64
import hashlib
import io
import os
import random
import threading
import time
import urllib.parse
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np
from PIL import Image

from sensei.errors import ConfigError, redact, register_secret
from sensei.labeling.annotators import Annotator, AnnotatorError, Answer, Completion, Query
from sensei.labeling.parse import parse_answer
from sensei.labeling.pricing import PriceTable, load_prices
from sensei.labeling.prompts import Message
from sensei.labeling.replies import ProtocolFault, Reply, parse_reply

RETRYABLE_STATUS = (408, 409, 429)
IMAGE_FORMATS = ("png", "jpeg")
#: The default key variable: when it is unset, a base URL other than OpenAI's is taken as a keyless server.
DEFAULT_KEY_ENV = "OPENAI_API_KEY"
#: ``--api-key-env`` values that say "this server needs no key".
NO_KEY = ("none", "")


def image_data_url(image: np.ndarray, image_format: str = "png", quality: int = 90) -> str:
    """An HxWx3 uint8 image as a ``data:image/png;base64,...`` (or ``image/jpeg``, at ``quality``) URL."""
    if image_format not in IMAGE_FORMATS:
        raise ConfigError(f"annotate.image_format must be one of {', '.join(IMAGE_FORMATS)}, got {image_format!r}")
    buf = io.BytesIO()
    pil = Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8))
    if image_format == "png":
        pil.save(buf, format="PNG")
    else:
        pil.save(buf, format="JPEG", quality=quality)
    return f"data:image/{image_format};base64," + base64.b64encode(buf.getvalue()).decode("ascii")


class ImageEncoder:
    """Data URLs of frames, each distinct frame encoded once, the encoding done in a thread pool.

    The cache is keyed by a hash of the pixels (and shape), least recently used entries dropped
    beyond ``cache_mb`` of URLs. PIL's encoders and zlib release the GIL, so the pool's threads
    encode in parallel with each other and with the event loop.
    """

    def __init__(self, image_format: str = "png", quality: int = 90, cache_mb: float = 64.0,
                 workers: int | None = None):
        if image_format not in IMAGE_FORMATS:
            raise ConfigError(f"annotate.image_format must be one of {', '.join(IMAGE_FORMATS)}, "
                              f"got {image_format!r}")
        if not 1 <= quality <= 95:
            raise ConfigError(f"annotate.jpeg_quality must be in 1..95, got {quality}")
        self.image_format, self.quality = image_format, quality
        self.cache_chars = int(cache_mb * 2**20)
        self.encoded = 0  # frames actually encoded (cache misses)
        self._cache: OrderedDict[bytes, str] = OrderedDict()
        self._cached_chars = 0
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(max_workers=workers or min(4, os.cpu_count() or 1),
                                        thread_name_prefix="sensei-encode")

    def url(self, image: np.ndarray) -> str:
        """The data URL of ``image``, from the cache when this frame was encoded before (thread-safe)."""
        image = np.ascontiguousarray(image, dtype=np.uint8)
        digest = hashlib.blake2b(np.asarray(image.shape, np.int64).tobytes(), digest_size=16)
        digest.update(image.data)
        key = digest.digest()
        with self._lock:
            url = self._cache.get(key)
            if url is not None:
                self._cache.move_to_end(key)
                return url
        url = image_data_url(image, self.image_format, self.quality)
        with self._lock:
            if key not in self._cache:
                self.encoded += 1
                self._cache[key] = url
                self._cached_chars += len(url)
                while self._cached_chars > self.cache_chars and len(self._cache) > 1:
                    self._cached_chars -= len(self._cache.popitem(last=False)[1])
        return url

    async def urls(self, images: list[np.ndarray]) -> list[str]:
        """The data URLs of ``images``, computed in the pool while the event loop goes on."""
        if not images:
            return []
        loop = asyncio.get_running_loop()
        return list(await loop.run_in_executor(self._pool, lambda: [self.url(image) for image in images]))

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


async def to_openai_messages(messages: list[Message], detail: str, encoder: ImageEncoder) -> list[dict]:
    """Our conversation as chat-completions messages (text parts and image_url parts)."""
    images = [part for message in messages if message.role != "assistant"
              for part in message.parts if not isinstance(part, str)]
    urls = iter(await encoder.urls(images))
    out = []
    for message in messages:
        if message.role == "assistant":
            out.append({"role": "assistant", "content": "".join(p for p in message.parts if isinstance(p, str))})
            continue
        content = []
        for part in message.parts:
            if isinstance(part, str):
                content.append({"type": "text", "text": part})
            else:
                content.append({"type": "image_url", "image_url": {"url": next(urls), "detail": detail}})
        out.append({"role": message.role, "content": content})
    return out


class RateLimiter:
    """Spaces request starts at least ``1 / rate`` seconds apart (None: no limit)."""

    def __init__(self, rate: float | None):
        self.interval = 1.0 / rate if rate else 0.0
        self._next = 0.0

    async def wait(self) -> None:
        if not self.interval:
            return
        now = time.monotonic()
        slot = max(now, self._next)
        self._next = slot + self.interval
        if slot > now:
            await asyncio.sleep(slot - now)


class OpenAIAnnotator(Annotator):
    """Chat-completions annotator (temperature 0.2 as in the paper) with retries and accounting."""

    name = "openai"

    def __init__(self, model: str, *, base_url: str | None = None, api_key_env: str = "OPENAI_API_KEY",
                 temperature: float = 0.2, detail: str = "low", max_tokens: int = 16,
                 timeout: float = 60.0, retries: int = 6, backoff: float = 1.0, max_backoff: float = 60.0,
                 rate_limit: float | None = None, max_connections: int = 128,
                 prices: PriceTable | None = None, image_format: str = "png", jpeg_quality: int = 90):
        import openai

        if detail not in ("low", "high", "auto"):
            raise ConfigError(f"--detail must be low, high or auto, got {detail!r}")
        if base_url is not None:
            check_base_url(base_url)
        api_key = _api_key(api_key_env, base_url)
        self._model = model
        self.base_url = base_url
        self.temperature = temperature
        self.detail = detail
        self.max_tokens = max_tokens
        self.timeout = timeout
        self.retries = retries
        self.backoff = backoff
        self.max_backoff = max_backoff
        self.prices = prices or load_prices()
        self.limiter = RateLimiter(rate_limit)
        self.encoder = ImageEncoder(image_format, jpeg_quality)
        self.retried = 0  # attempts beyond the first, summed over all requests
        self._openai = openai
        # Keep a connection alive per request in flight (the SDK keeps 100): reconnecting costs a round trip.
        limits = type(openai.DEFAULT_CONNECTION_LIMITS)(max_connections=max(max_connections, 1000),
                                                        max_keepalive_connections=max_connections)
        self._client = openai.AsyncOpenAI(api_key=api_key, base_url=base_url, timeout=timeout, max_retries=0,
                                          http_client=openai.DefaultAsyncHttpxClient(limits=limits))

    @property
    def model(self) -> str:
        return self._model

    async def annotate(self, query: Query) -> Answer:
        started = time.time()
        if query.conversation is None:
            raise AnnotatorError("the openai annotator needs a prompt conversation")
        messages = await to_openai_messages(query.conversation, self.detail, self.encoder)
        reply, attempts, error = await self._create(messages, self.max_tokens)
        if reply is None:
            return Answer(None, "", attempts=attempts, error=error, started=started, finished=time.time())
        return Answer(parse_answer(reply.text, query.answers), reply.text, reply.prompt_tokens,
                      reply.completion_tokens, self._cost(reply), attempts, started=started, finished=time.time())

    async def complete(self, messages: list[Message]) -> Completion:
        max_tokens = max(self.max_tokens, 1024)  # a description, not a one-word answer
        reply, _, error = await self._create(await to_openai_messages(messages, self.detail, self.encoder),
                                             max_tokens)
        if reply is None:
            raise AnnotatorError(f"the context question failed after {self.retries + 1} attempts: {error}; check the "
                                 "server and re-run the same command (the job resumes)")
        return Completion(reply.text, reply.prompt_tokens, reply.completion_tokens, self._cost(reply))

    def _cost(self, reply: Reply) -> float:
        return self.prices.cost(self._model, reply.prompt_tokens, reply.completion_tokens)

    async def _create(self, messages: list[dict], max_tokens: int) -> tuple[Reply | None, int, str | None]:
        """(reply, attempts, last error); the reply is None once the retries are spent."""
        openai = self._openai
        error = ""
        for attempt in range(1, self.retries + 2):
            await self.limiter.wait()
            try:
                # The raw body, read here: the SDK's typed transform costs more CPU than the rest of a
                # request, and its lenient model would take {"choices": []} for a reply.
                response = await self._client.post(
                    "/chat/completions", cast_to=httpx.Response,
                    body={"model": self._model, "messages": messages, "temperature": self.temperature,
                          "max_tokens": max_tokens})
                return parse_reply(response.content), attempt, None
            except openai.APIStatusError as err:
                if err.status_code not in RETRYABLE_STATUS and err.status_code < 500:
                    raise AnnotatorError(f"{self.base_url or 'OpenAI'} refused the request "
                                         f"(HTTP {err.status_code}): {_short(err)}") from err
                error = f"HTTP {err.status_code}"
                delay = _retry_after(err)
            except (openai.APITimeoutError, openai.APIConnectionError) as err:
                error = self._connection_problem(err)
                delay = None
            except ProtocolFault as err:  # a 200 with no chat completion in it: a server fault
                error = redact(f"{str(self._client.base_url).rstrip('/')} {err}")
                delay = None
            if attempt <= self.retries:
                self.retried += 1
                if delay is None:
                    delay = self.backoff * 2 ** (attempt - 1) * random.uniform(0.5, 1.0)
                if self.on_retry is not None:
                    self.on_retry(f"{error}; retry {attempt} of {self.retries}")
                await asyncio.sleep(min(delay, self.max_backoff))
        return None, self.retries + 1, error

    def _connection_problem(self, err: Exception) -> str:
        """``"cannot reach URL: reason"`` for a timeout or a connection error (the cause's own words)."""
        url = str(self._client.base_url).rstrip("/")
        if isinstance(err, self._openai.APITimeoutError):
            return f"no reply from {url} within {self.timeout:g} s (timeout)"
        chain, cause = [], err.__cause__ or err.__context__
        while cause is not None and len(chain) < 10:
            chain.append(cause)
            cause = cause.__cause__ or cause.__context__
        coded = [c for c in chain if isinstance(c, OSError) and c.errno]  # e.g. ECONNREFUSED deep in the chain
        if coded:
            reason = os.strerror(coded[-1].errno).lower()
        else:
            reason = next((str(c) for c in reversed(chain) if str(c)), str(err))
        return f"cannot reach {url}: {reason}"

    async def aclose(self) -> None:
        await self._client.close()
        self.encoder.close()


def check_base_url(base_url: str) -> None:
    """A ConfigError at once when ``base_url`` is not an http(s) URL (retrying cannot fix it)."""
    parsed = urllib.parse.urlsplit(base_url)
    if parsed.scheme not in ("http", "https") or not parsed.netloc:
        example = f"http://{base_url.split('://', 1)[-1].lstrip('/')}" if base_url else "http://localhost:8000/v1"
        raise ConfigError(f"--base-url {base_url!r} is not an http(s) URL",
                          fix=f"write it with its scheme and host, e.g. {example}")


def _api_key(api_key_env: str, base_url: str | None) -> str:
    """The key to send: the variable's value (registered for redaction), or a placeholder for a keyless server."""
    to_openai = base_url is None or "api.openai.com" in base_url
    if api_key_env.strip().lower() in NO_KEY:
        if to_openai:
            raise ConfigError("--api-key-env none sends no key, which the OpenAI API refuses",
                              fix=f"name the variable that holds your key, e.g. --api-key-env {DEFAULT_KEY_ENV}")
        return "not-needed"  # local servers (vLLM, Ollama, llama.cpp) accept any key
    api_key = os.environ.get(api_key_env)
    if api_key:
        register_secret(api_key)  # whatever a server echoes, the key's value is never printed or stored
        return api_key
    if to_openai:
        raise ConfigError(f"set the API key in the environment variable {api_key_env} "
                          "(or name another one with --api-key-env)")
    if api_key_env != DEFAULT_KEY_ENV:  # named on purpose: sending a placeholder would read as a wrong key
        raise ConfigError(f"--api-key-env {api_key_env}: the environment variable {api_key_env} is not set",
                          fix=f"export {api_key_env}=YOUR_KEY first, or pass --api-key-env none for a server "
                              "that needs no key")
    return "not-needed"


def _retry_after(err) -> float | None:
    value = err.response.headers.get("retry-after") if err.response is not None else None
    try:
        return max(0.0, float(value)) if value is not None else None
    except ValueError:
        return None


def _short(err) -> str:
    return redact(getattr(err, "message", err))[:300]
