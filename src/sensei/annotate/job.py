"""An annotation job: sample pairs into the label store, then label the pending ones concurrently.

Resuming is re-running: pairs are sampled once (a seeded stream, so asking for more pairs
extends the job), a pair is closed in the same transaction as its last request, and a pending
pair's already answered views are never asked again. A kill loses only the requests in flight.

With several views (paper, Robodesk: right and left camera) each pair is asked once per view,
in the same presentation order, and kept only when every view gives the same answer.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
from collections import OrderedDict
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from sensei.annotate.annotators import Annotator, Query
from sensei.annotate.pairs import PairRef, chunk_path, index_steps, sample_pairs
from sensei.annotate.parse import canonical_label
from sensei.annotate.pricing import TOKENS_PER_MESSAGE, PriceTable, image_tokens, text_tokens
from sensei.annotate.prompts import PromptTemplate, pick_context
from sensei.annotate.store import LabelStore, PendingPair, job_path
from sensei.errors import ConfigError, SenseiError

# Meta entries that must match when a job is resumed (otherwise labels would be mixed).
FIXED_META = ("annotator", "model", "prompt", "prompt_version", "views", "train_view",
              "seed", "contrastive", "contrastive_threshold")


@dataclass
class JobSettings:
    """What to annotate and how; the CLI flags of ``sensei annotate``."""

    job: str = "default"
    num_pairs: int = 1000
    seed: int = 0
    views: tuple[str, ...] = ("main",)
    train_view: str = "main"
    contrastive: float = 0.0  # privileged: share of pairs drawn across the oracle threshold
    contrastive_threshold: float = 0.0
    same_episode: bool = False
    concurrency: int = 16
    limit: int | None = None  # requests sent by this invocation at most


@dataclass
class JobProgress:
    """Counters the progress bar shows."""

    total: int
    closed: int
    spent: float
    sent: int = 0
    failed: int = 0


@dataclass
class Estimate:
    """The dry-run forecast of a job's remaining work."""

    pairs: int
    requests: int
    prompt_tokens: int
    completion_tokens: int
    cost: float
    priced: bool


@dataclass
class StepData:
    """What a query needs of one step."""

    frames: dict[str, np.ndarray]
    oracle_score: float
    vector: np.ndarray | None


def env_id_of(run_dir: str | os.PathLike) -> str:
    """The env id recorded in the run's config.yaml, or '' if the run has none."""
    path = Path(run_dir) / "config.yaml"
    if not path.exists():
        return ""
    data = yaml.safe_load(path.read_text()) or {}
    return str((data.get("env") or {}).get("id", ""))


def job_meta(run_dir: str | os.PathLike, settings: JobSettings, annotator: Annotator,
             prompt: PromptTemplate | None, env_id: str) -> dict[str, object]:
    """The meta entries a job is created with."""
    return {
        "run_dir": str(Path(run_dir).resolve()),
        "annotator": annotator.name,
        "model": annotator.model,
        "prompt": prompt.name if prompt and annotator.uses_prompt else "none",
        "prompt_version": prompt.version if prompt and annotator.uses_prompt else "none",
        "views": list(settings.views),
        "train_view": settings.train_view,
        "env": env_id,
        "seed": str(settings.seed),
        "contrastive": str(settings.contrastive),
        "contrastive_threshold": str(settings.contrastive_threshold),
    }


def plan_pairs(run_dir: str | os.PathLike, settings: JobSettings) -> list[PairRef]:
    """The job's pair stream (first ``num_pairs``), sampled from the run's replay."""
    views = tuple(dict.fromkeys((*settings.views, settings.train_view)))
    index = index_steps(run_dir, views)
    if len(index) == 0:
        raise SenseiError(f"{run_dir} has no replay steps with annotation frames {list(views)}: "
                          "is it a collected run folder (RUN_DIR/replay/...)?")
    return sample_pairs(index, settings.num_pairs, settings.seed, contrastive=settings.contrastive,
                        threshold=settings.contrastive_threshold, same_episode=settings.same_episode)


def open_job(run_dir: str | os.PathLike, settings: JobSettings, annotator: Annotator,
             prompt: PromptTemplate | None, env_id: str = "") -> tuple[LabelStore, int]:
    """Create or resume the job's label store; returns it and the number of pairs added now."""
    store = LabelStore(job_path(run_dir, settings.job))
    wanted = job_meta(run_dir, settings, annotator, prompt, env_id)
    existing = store.meta()
    if existing:
        changed = [k for k in FIXED_META if k in existing and existing[k] != _meta_text(wanted[k])]
        if changed:
            store.close()
            details = ", ".join(f"{k}: {existing[k]} -> {_meta_text(wanted[k])}" for k in changed)
            raise ConfigError(f"job {settings.job!r} was created with other settings ({details}); "
                              "re-run with the same settings to resume, or pass --job NEW_NAME")
    else:
        store.set_meta({**wanted, "created": datetime.now(timezone.utc).isoformat()})
    added = 0
    if sum(store.counts().values()) < settings.num_pairs:
        added = store.add_pairs(plan_pairs(run_dir, settings))
    return store, added


def _meta_text(value: object) -> str:
    return value if isinstance(value, str) else json.dumps(value)


class FrameSource:
    """Loads the steps of pairs from replay chunks, keeping a few chunks decoded."""

    def __init__(self, run_dir: str | os.PathLike, views: tuple[str, ...], cache_chunks: int = 32):
        self.run_dir = Path(run_dir)
        self.views = views
        self.cache_chunks = cache_chunks
        self._chunks: OrderedDict[Path, dict[str, np.ndarray]] = OrderedDict()

    def step(self, ref: str) -> StepData:
        """The frames (every view), oracle score and vector of the step ``ref`` names."""
        path, index = chunk_path(self.run_dir, ref)
        chunk = self._chunk(path)
        mask = chunk["frame_mask"]
        if not mask[index]:
            raise SenseiError(f"{ref}: this step's annotation frames were not kept")
        row = int(mask[:index].sum())
        frames = {}
        for view in self.views:
            if f"frames/{view}" not in chunk:
                raise SenseiError(f"{ref}: no annotation frame {view!r} (chunk has "
                                  f"{sorted(k[7:] for k in chunk if k.startswith('frames/'))})")
            frames[view] = chunk[f"frames/{view}"][row]
        score = float(chunk["oracle_score"][index]) if "oracle_score" in chunk else math.nan
        vector = chunk["vector"][index] if "vector" in chunk else None
        return StepData(frames, score, vector)

    def steps(self, refs: list[str]) -> dict[str, StepData]:
        """Several steps, loading each chunk once (refs are grouped by chunk)."""
        return {ref: self.step(ref) for ref in sorted(set(refs))}

    def _chunk(self, path: Path) -> dict[str, np.ndarray]:
        if path in self._chunks:
            self._chunks.move_to_end(path)
            return self._chunks[path]
        if not path.exists():
            raise SenseiError(f"replay chunk {path} is missing: was the run folder moved or pruned?")
        # Only the keys a query needs: the 64x64 agent images are most of a chunk's bytes.
        wanted = {"frame_mask", "oracle_score", "vector", *(f"frames/{v}" for v in self.views)}
        with np.load(path, allow_pickle=False) as npz:
            chunk = {key: npz[key] for key in npz.files if key in wanted}
        self._chunks[path] = chunk
        if len(self._chunks) > self.cache_chunks:
            self._chunks.popitem(last=False)
        return chunk


class AnnotationJob:
    """Labels the pending pairs of one job's store with one annotator."""

    def __init__(self, run_dir: str | os.PathLike, store: LabelStore, annotator: Annotator,
                 prompt: PromptTemplate | None, settings: JobSettings,
                 on_progress: Callable[[JobProgress], None] | None = None):
        if annotator.uses_prompt and prompt is None:
            raise ConfigError(f"the {annotator.name} annotator needs a prompt (--prompt)")
        self.run_dir = Path(run_dir)
        self.store = store
        self.annotator = annotator
        self.prompt = prompt if annotator.uses_prompt else None
        self.settings = settings
        self.views = settings.views
        self.source = FrameSource(run_dir, self.views)
        self.on_progress = on_progress
        counts = store.counts()
        self.progress = JobProgress(total=sum(counts.values()), closed=counts["done"] + counts["invalid"],
                                    spent=store.spent() + float(store.meta().get("context_cost", 0)))
        self.context_answers: list[str] = []
        self.context_image: np.ndarray | None = None

    def _limit_reached(self) -> bool:
        return self.settings.limit is not None and self.progress.sent >= self.settings.limit

    async def run(self) -> JobProgress:
        """Label every pending pair (or until ``limit`` requests were sent); returns the counters."""
        pending = self.store.pending()
        if self.prompt is not None and self.prompt.context is not None and pending:
            await self._ensure_context(pending[0])
        answered = self.store.answered_views()
        queue: asyncio.Queue = asyncio.Queue(maxsize=2 * self.settings.concurrency)
        block = max(64, 2 * self.settings.concurrency)  # small: the first requests start early

        async def produce() -> None:
            for start in range(0, len(pending), block):
                if self._limit_reached():
                    break
                pairs = pending[start:start + block]
                steps = await asyncio.to_thread(self.source.steps, [r for p in pairs for r in (p.ref_a, p.ref_b)])
                for pair in pairs:
                    await queue.put((pair, steps[pair.ref_a], steps[pair.ref_b]))
            for _ in range(self.settings.concurrency):
                await queue.put(None)

        async def work() -> None:
            while (item := await queue.get()) is not None:
                await self._annotate_pair(*item, answered.get(item[0].id, {}))

        tasks = [asyncio.create_task(produce())] + [
            asyncio.create_task(work()) for _ in range(self.settings.concurrency)]
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_EXCEPTION)
            for task in done:
                if task.exception() is not None:
                    raise task.exception()
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            await self.annotator.aclose()
        return self.progress

    async def _annotate_pair(self, pair: PendingPair, step_a: StepData, step_b: StepData,
                             answered: dict[str, int | None]) -> None:
        first, second = (step_b, step_a) if pair.swapped else (step_a, step_b)
        collected = dict(answered)
        for view in self.views:
            final = _final_label(collected, self.views, pair.swapped)
            if final is not None:
                self.store.finish(pair.id, *final)
                break
            if view in collected:
                continue
            if self._limit_reached():
                return
            self.progress.sent += 1
            answer = await self.annotator.annotate(self._query(pair, view, first, second))
            self.progress.spent += answer.cost
            if answer.error is not None:  # retries spent: the pair stays pending for a re-run
                self.store.record(pair.id, view, answer)
                self.progress.failed += 1
                return
            collected[view] = answer.answer
            final = _final_label(collected, self.views, pair.swapped)
            self.store.record(pair.id, view, answer, final)
            if final is not None:
                break
        self.progress.closed += 1
        if self.on_progress is not None:
            self.on_progress(self.progress)

    def _query(self, pair: PendingPair, view: str, first: StepData, second: StepData) -> Query:
        images = (first.frames[view], second.frames[view])
        conversation = None
        answers: tuple[int, ...] = (0, 1, 2, 3)
        if self.prompt is not None:
            answers = self.prompt.answers
            flags = None
            if self.prompt.inventory is not None:
                flags = (_item_flag(first, self.prompt.inventory.flag_index, pair.ref_b if pair.swapped else pair.ref_a),
                         _item_flag(second, self.prompt.inventory.flag_index, pair.ref_a if pair.swapped else pair.ref_b))
            context = (pick_context(self.context_answers, pair.id, self.settings.seed)
                       if self.prompt.context is not None else None)
            conversation = self.prompt.conversation(images, context_answer=context,
                                                    context_image=self.context_image, flags=flags)
        return Query(pair.id, view, images, (first.oracle_score, second.oracle_score), conversation, answers)

    async def _ensure_context(self, first_pair: PendingPair) -> None:
        """Generate the multi-turn context once per job (stored in meta), or reload it."""
        spec = self.prompt.context
        meta = self.store.meta()
        image_ref = meta.get("context_image", first_pair.ref_a)
        if spec.image:
            self.context_image = self.source.step(image_ref).frames[self.views[0]]
        if "context" in meta:
            self.context_answers = json.loads(meta["context"])
            return
        messages = self.prompt.context_messages(self.context_image)
        completions = await asyncio.gather(*(self.annotator.complete(messages) for _ in range(spec.samples)))
        cost = sum(c.cost for c in completions)
        self.context_answers = [c.text for c in completions]
        self.progress.spent += cost
        self.store.set_meta({"context": self.context_answers, "context_image": image_ref,
                             "context_cost": str(cost),
                             "context_tokens": [[c.prompt_tokens, c.completion_tokens] for c in completions]})


def _final_label(collected: dict[str, int | None], views: tuple[str, ...],
                 swapped: bool) -> tuple[str, int] | None:
    """(status, canonical label) once the pair is decided, None while views are missing."""
    if any(answer is None for answer in collected.values()):
        return "invalid", 3
    if any(view not in collected for view in views):
        return None
    answers = {collected[view] for view in views}
    if len(answers) > 1:
        return "invalid", 3
    return "done", canonical_label(answers.pop(), swapped)


def _item_flag(step: StepData, flag_index: int, ref: str) -> bool:
    if step.vector is None:
        raise SenseiError(f"{ref}: the prompt's inventory text needs the chunk's 'vector' (item flag)")
    return bool(step.vector[flag_index] > 0.5)


def estimate(run_dir: str | os.PathLike, pairs: int, settings: JobSettings, annotator_model: str,
             prompt: PromptTemplate | None, prices: PriceTable, detail: str, max_tokens: int,
             sample_ref: str | None, context_done: bool) -> Estimate:
    """Forecast tokens and cost of labelling ``pairs`` pairs (one request per view each)."""
    requests = pairs * len(settings.views)
    if prompt is None or requests == 0:
        return Estimate(pairs, requests, 0, 0, 0.0, priced=False)
    height, width = 224, 224
    if sample_ref is not None:
        frame = FrameSource(run_dir, settings.views[:1]).step(sample_ref).frames[settings.views[0]]
        height, width = frame.shape[:2]
    per_image = image_tokens(height, width, detail)
    prompt_tokens = TOKENS_PER_MESSAGE + text_tokens(prompt.pair) + 2 * per_image
    completion = min(prompt.expected_completion_tokens, max_tokens)
    context_prompt = context_completion = 0
    if prompt.context is not None:
        question = TOKENS_PER_MESSAGE + text_tokens(prompt.context.question) + (per_image if prompt.context.image else 0)
        # Every pair carries the question and one generated answer in its context.
        prompt_tokens += question + TOKENS_PER_MESSAGE + prompt.context.expected_completion_tokens
        if not context_done:
            context_prompt = prompt.context.samples * question
            context_completion = prompt.context.samples * prompt.context.expected_completion_tokens
    total_prompt = requests * prompt_tokens + context_prompt
    total_completion = requests * completion + context_completion
    return Estimate(pairs, requests, total_prompt, total_completion,
                    prices.cost(annotator_model, total_prompt, total_completion), prices.known(annotator_model))


def run_job(run_dir: str | os.PathLike, store: LabelStore, annotator: Annotator, prompt: PromptTemplate | None,
            settings: JobSettings, on_progress: Callable[[JobProgress], None] | None = None) -> JobProgress:
    """Synchronous wrapper: label the pending pairs of ``store``."""
    job = AnnotationJob(run_dir, store, annotator, prompt, settings, on_progress)
    return asyncio.run(job.run())

