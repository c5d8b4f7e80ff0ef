"""An annotation job: sample pairs into the label store, then label the pending ones concurrently.

Resuming is re-running: pairs are sampled once (a seeded stream, so asking for more pairs
extends the job), a pair is closed in the same transaction as its last request, and a pending
pair's already answered views are never asked again. A kill loses only the requests in flight.

With several views (paper, Robodesk: right and left camera) each pair is asked once per view,
in the same presentation order, and kept only when every view gives the same answer. Each view
may have its own annotator (the paper's Robodesk labels: GPT-4 Turbo on one camera, GPT-4o on
the other); the label store records the model of every view in meta ``models``.

Prompts are built in :mod:`sensei.labeling.prompts`, costs estimated in :mod:`sensei.labeling.pricing`,
and the steps of the pairs read with :mod:`sensei.data.reader`.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from sensei.config import read_config
from sensei.data.reader import ReplayReader, StepData
from sensei.errors import ConfigError, SenseiError, redact
from sensei.guard import Terminated
from sensei.labeling.annotators import Annotators, Query, per_view_text, view_annotators
from sensei.labeling.pairs import PairRef, count_pairs, index_steps, sample_pairs
from sensei.labeling.parse import final_label
from sensei.labeling.prompts import PromptTemplate, pick_context
from sensei.labeling.replies import RAW_CAP, cap_text
from sensei.labeling.store import LabelStore, PendingPair
from sensei.labeling.watch import ParseWatch
from sensei.paths import CONFIG_FILE
from sensei.rundir import ResumeRules, label_store_path

#: The per-step values a query reads besides the frames.
QUERY_KEYS = ("oracle_score", "vector")

#: Seconds the requests in flight get to arrive (and be stored) after SIGTERM, at least; an annotator with a
#: longer request timeout (``timeout``) gets that long, since a reply already paid for may still come.
STOP_GRACE_S = 8.0
#: The meta entries that must match when a job is resumed (otherwise labels would be mixed); the others
#: (where the run folder is, the context generated, ...) may change, and more pairs extend the job.
JOB_RULES = ResumeRules(fixed=("annotator", "model", "prompt", "prompt_version", "views", "train_view",
                               "seed", "contrastive", "contrastive_threshold"))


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
    last_error: str = ""  # why the last failed request failed
    retrying: str = ""  # why requests are being retried now ("" once one is answered)


def env_id_of(run_dir: str | os.PathLike) -> str:
    """The env id recorded in the run's config.yaml, or '' if the run has none (a ConfigError naming the
    file when it is unreadable)."""
    path = Path(run_dir) / CONFIG_FILE
    return read_config(path).env.id if path.exists() else ""


def job_meta(run_dir: str | os.PathLike, settings: JobSettings, annotator: Annotators,
             prompt: PromptTemplate | None, env_id: str) -> dict[str, object]:
    """The meta entries a job is created with (``model``: one id, or ``VIEW=MODEL,...`` per view)."""
    per_view = view_annotators(annotator, settings.views)
    uses_prompt = prompt is not None and any(a.uses_prompt for a in per_view.values())
    models = {view: a.model for view, a in per_view.items()}
    return {
        "run_dir": str(Path(run_dir).resolve()),
        "annotator": per_view_text({view: a.name for view, a in per_view.items()}),
        "model": per_view_text(models),
        "models": models,
        "prompt": prompt.name if uses_prompt else "none",
        "prompt_version": prompt.version if uses_prompt else "none",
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
    if len(index) >= 2 and 0.0 <= settings.contrastive <= 1.0:
        available = count_pairs(index, contrastive=settings.contrastive, threshold=settings.contrastive_threshold,
                                same_episode=settings.same_episode)
        if settings.num_pairs > available:
            within = "" if settings.same_episode else ", from different episodes"
            raise SenseiError(f"--pairs {settings.num_pairs}: the replay of {run_dir} holds only {available:,} "
                              f"distinct pairs ({len(index):,} steps with annotation frames{within}); ask for at "
                              f"most {available} pairs, or collect more steps"
                              + ("" if settings.same_episode else " (or allow --same-episode pairs)"))
    return sample_pairs(index, settings.num_pairs, settings.seed, contrastive=settings.contrastive,
                        threshold=settings.contrastive_threshold, same_episode=settings.same_episode)


def open_job(run_dir: str | os.PathLike, settings: JobSettings, annotator: Annotators,
             prompt: PromptTemplate | None, env_id: str = "", path: Path | None = None) -> tuple[LabelStore, int]:
    """Create or resume the job's label store (at ``path``, default: the job's in ``run_dir``); returns it
    and the number of pairs added now."""
    path = path if path is not None else label_store_path(run_dir, settings.job)
    planned = None if path.exists() else plan_pairs(run_dir, settings)  # a new job's pairs: checked before its store
    store = LabelStore(path)
    wanted = job_meta(run_dir, settings, annotator, prompt, env_id)
    existing = store.meta()
    if existing:
        try:
            JOB_RULES.check(existing, {k: _meta_text(v) for k, v in wanted.items()},
                            f"job {settings.job!r} was created with other settings",
                            "re-run with the same settings to resume, or pass --job NEW_NAME")
        except ConfigError:
            store.close()
            raise
    else:
        store.set_meta({**wanted, "created": datetime.now(timezone.utc).isoformat()})
    added = 0
    if sum(store.counts().values()) < settings.num_pairs:
        try:
            added = store.add_pairs(planned if planned is not None else plan_pairs(run_dir, settings))
        except BaseException:
            store.close()
            raise
    return store, added


def _meta_text(value: object) -> str:
    return value if isinstance(value, str) else json.dumps(value)


class AnnotationJob:
    """Labels the pending pairs of one job's store with one annotator, or one per view."""

    def __init__(self, run_dir: str | os.PathLike, store: LabelStore, annotator: Annotators,
                 prompt: PromptTemplate | None, settings: JobSettings,
                 on_progress: Callable[[JobProgress], None] | None = None):
        self.annotators = view_annotators(annotator, settings.views)
        needs_prompt = [a.name for a in self.annotators.values() if a.uses_prompt]
        if needs_prompt and prompt is None:
            raise ConfigError(f"the {needs_prompt[0]} annotator needs a prompt (--prompt)")
        self.run_dir = Path(run_dir)
        self.store = store
        self.prompt = prompt if needs_prompt else None
        self.settings = settings
        self.views = settings.views
        self.source = ReplayReader(run_dir, keys=QUERY_KEYS, views=self.views)
        self.on_progress = on_progress
        counts = store.counts()
        self.progress = JobProgress(total=sum(counts.values()), closed=counts["done"] + counts["invalid"],
                                    spent=store.spent() + float(store.meta().get("context_cost", 0)))
        self.context_answers: list[str] = []
        self.context_image: np.ndarray | None = None
        self._stop, self._hurry = asyncio.Event(), asyncio.Event()  # SIGTERM: stop sending; stop waiting
        models = per_view_text({view: a.model for view, a in self.annotators.items()})
        self.watch = ParseWatch(self.prompt.answers, self.prompt.name, models) if self.prompt else None
        for each in self.annotators.values():
            each.on_retry = self._on_retry

    def _on_retry(self, why: str) -> None:
        self.progress.retrying = why
        if self.on_progress is not None:
            self.on_progress(self.progress)

    def _limit_reached(self) -> bool:
        return self.settings.limit is not None and self.progress.sent >= self.settings.limit

    async def run(self) -> JobProgress:
        """Label every pending pair (or until ``limit`` requests were sent); returns the counters.

        On SIGTERM no new request is sent, the ones in flight are stored as they arrive (for at most their
        timeout, and :data:`STOP_GRACE_S`; a second SIGTERM stops at once) and :class:`Terminated` is raised.
        When the replies mostly give no answer (:class:`sensei.labeling.watch.ParseWatch`) the job stops
        too, puts the pairs they closed back to pending and raises an AnnotatorError.
        """
        restore = self._catch_sigterm()
        try:
            await self._run()
        finally:
            restore()
        if self._stop.is_set():
            raise Terminated()
        if self.watch is not None and self.watch.failed():
            reopened = self.store.reopen_unparseable(self.watch.unparseable)
            raise self.watch.error(reopened)
        return self.progress

    def _catch_sigterm(self) -> Callable[[], None]:
        """Route SIGTERM to a graceful stop while the event loop runs; returns the undo."""
        loop = asyncio.get_running_loop()
        try:
            previous = signal.getsignal(signal.SIGTERM)
            loop.add_signal_handler(signal.SIGTERM, self._request_stop)
        except (ValueError, RuntimeError, NotImplementedError, OSError):  # not the main thread, or no signals
            return lambda: None

        def restore() -> None:
            loop.remove_signal_handler(signal.SIGTERM)
            signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)

        return restore

    def _request_stop(self) -> None:
        if not self._stop.is_set():
            print(f"sensei: stopping (SIGTERM): storing the replies in flight as they arrive, for up to "
                  f"{self._grace_s():g} s; SIGTERM again to stop now", file=sys.stderr, flush=True)
        (self._hurry if self._stop.is_set() else self._stop).set()

    def _grace_s(self) -> float:
        return max([STOP_GRACE_S] + [float(getattr(a, "timeout", 0.0)) for a in self.annotators.values()])

    async def _grace_over(self) -> None:
        """Returns once a stop was requested and the requests in flight had their grace period."""
        await self._stop.wait()
        try:
            await asyncio.wait_for(self._hurry.wait(), self._grace_s())
        except asyncio.TimeoutError:
            pass

    def _stopping(self) -> bool:
        return self._stop.is_set() or self._limit_reached() or (self.watch is not None and self.watch.tripped)

    async def _run(self) -> None:
        pending = self.store.pending()
        if self.prompt is not None and self.prompt.context is not None and pending:
            await self._ensure_context(pending[0])
        if self._stop.is_set():
            return
        answered = self.store.answered_views()
        queue: asyncio.Queue = asyncio.Queue(maxsize=2 * self.settings.concurrency)
        block = max(64, 2 * self.settings.concurrency)  # small: the first requests start early

        async def produce() -> None:
            for start in range(0, len(pending), block):
                if self._stopping():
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
        grace = asyncio.create_task(self._grace_over())
        try:
            remaining = set(tasks)
            while remaining:  # the first failure stops the job; a stop's grace period ends it
                done, remaining = await asyncio.wait(remaining | {grace}, return_when=asyncio.FIRST_COMPLETED)
                if grace in done:
                    break
                remaining.discard(grace)
                for task in done:
                    if task.exception() is not None:
                        raise task.exception()
        finally:
            for task in (*tasks, grace):
                task.cancel()
            await asyncio.gather(*tasks, grace, return_exceptions=True)
            for annotator in {id(a): a for a in self.annotators.values()}.values():
                await annotator.aclose()

    async def _annotate_pair(self, pair: PendingPair, step_a: StepData, step_b: StepData,
                             answered: dict[str, int | None]) -> None:
        first, second = (step_b, step_a) if pair.swapped else (step_a, step_b)
        collected = dict(answered)
        for view in self.views:
            final = final_label(collected, self.views, pair.swapped)
            if final is not None:
                self.store.finish(pair.id, *final)
                break
            if view in collected:
                continue
            if self._stopping():
                return
            self.progress.sent += 1
            answer = await self.annotators[view].annotate(self._query(pair, view, first, second))
            self.progress.spent += answer.cost
            if answer.error is not None:  # retries spent: the pair stays pending for a re-run
                self.store.record(pair.id, view, answer)
                self.progress.failed += 1
                self.progress.last_error = answer.error
                return
            self.progress.retrying = ""
            if self.watch is not None:
                self.watch.observe(pair.id, answer)
            collected[view] = answer.answer
            final = final_label(collected, self.views, pair.swapped)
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
                index = self.prompt.inventory.flag_index
                flags = (_item_flag(first, index, pair.ref_b if pair.swapped else pair.ref_a),
                         _item_flag(second, index, pair.ref_a if pair.swapped else pair.ref_b))
            context = (pick_context(self.context_answers, pair.id, self.settings.seed)
                       if self.prompt.context is not None else None)
            conversation = self.prompt.conversation(images, context_answer=context,
                                                    context_image=self.context_image, flags=flags)
        return Query(pair.id, view, images, (first.oracle_score, second.oracle_score), conversation, answers)

    async def _ensure_context(self, first_pair: PendingPair) -> None:
        """Generate the multi-turn context once per job (stored in meta), or reload it.

        The first view's annotator answers it, from the first view's frame; every view's pairs share it.
        """
        spec = self.prompt.context
        meta = self.store.meta()
        image_ref = meta.get("context_image", first_pair.ref_a)
        if spec.image:
            self.context_image = self.source.step(image_ref).frames[self.views[0]]
        if "context" in meta:
            self.context_answers = json.loads(meta["context"])
            return
        messages = self.prompt.context_messages(self.context_image)
        annotator = self.annotators[self.views[0]]
        completions = await asyncio.gather(*(annotator.complete(messages) for _ in range(spec.samples)))
        cost = sum(c.cost for c in completions)
        # A server may echo the key; a description is shown with every pair, so a runaway one is cut.
        self.context_answers = [redact(cap_text(c.text, 4 * RAW_CAP)) for c in completions]
        self.progress.spent += cost
        self.store.set_meta({"context": self.context_answers, "context_image": image_ref,
                             "context_cost": str(cost),
                             "context_tokens": [[c.prompt_tokens, c.completion_tokens] for c in completions]})


def _item_flag(step: StepData, flag_index: int, ref: str) -> bool:
    if step.vector is None:
        raise SenseiError(f"{ref}: the prompt's inventory text needs the chunk's 'vector' (item flag)")
    return bool(step.vector[flag_index] > 0.5)


def run_job(run_dir: str | os.PathLike, store: LabelStore, annotator: Annotators, prompt: PromptTemplate | None,
            settings: JobSettings, on_progress: Callable[[JobProgress], None] | None = None) -> JobProgress:
    """Synchronous wrapper: label the pending pairs of ``store``."""
    job = AnnotationJob(run_dir, store, annotator, prompt, settings, on_progress)
    return asyncio.run(job.run())

