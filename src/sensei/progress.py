"""One progress bar for every long phase (training, annotation, distillation, relabelling, env checks).

The bar is one line that fits the terminal (80 columns included): the label, the bar, the done /
total count, the elapsed time and an ETA always show; the extra fields follow in the order given
and are dropped from the end when the line would not fit (then the bar shrinks, then the label).
The ETA divides what is left by a smoothed rate (an exponential moving average over about
:data:`ETA_TIME_CONSTANT_S` seconds), so it does not swing with every slow or fast interval;
units before ``eta_after`` (e.g. a training run's random prefill steps, far faster than the
training ones) are not counted in the rate, and no ETA is shown until it is passed.

When the output is not a terminal (nohup, CI, ``> log``) there is no bar to redraw: a plain line
(label, done/total, percent, elapsed, ETA, rate and the fields) is printed every
:data:`PLAIN_EVERY_S` seconds instead (``SENSEI_PROGRESS_EVERY`` sets it), and a last one at the end
when any was printed, so a command that ends quickly prints nothing extra.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Sequence
from typing import Any

ETA_TIME_CONSTANT_S = 120.0  # the smoothed rate's memory
#: Seconds between two plain progress lines when the output is not a terminal.
PLAIN_EVERY_S = 30.0
_LABEL_MIN, _BAR_MIN, _BAR_MAX = 12, 6, 30


def _clock(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "-:--:--"
    seconds = max(0, int(round(seconds)))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def _parts(value: Any) -> list[str]:
    """A field's parts: a list/tuple gives one part per item (dropped one at a time), anything else one."""
    items = value if isinstance(value, (list, tuple)) else [value]
    return [str(x) for x in items if x is not None and str(x) != ""]


def fit_line(label: str, done: int, total: int, elapsed: float | None, eta: float | None,
             extras: Sequence[str], width: int) -> tuple[str, int, list[str]]:
    """Lay out one progress line in ``width`` columns: ``(label shown, bar width (0: none), extras shown)``.

    The count and the times always show; extras are kept in order while the label (at least
    12 characters of it) and a bar of at least 6 still fit; then the bar takes what is left (at most 30).
    """
    core = len(f"{done}/{total} {_clock(elapsed)} eta {_clock(eta)}")
    avail = max(width - 1, core)  # the last column stays free: a line that fills it wraps on some terminals
    label_min = min(len(label), _LABEL_MIN)
    shown: list[str] = []
    used = core
    for part in extras:
        if label_min + 1 + _BAR_MIN + 1 + used + 1 + len(part) > avail:
            break
        shown.append(part)
        used += 1 + len(part)
    room = avail - used  # for "label bar " (with the spaces)
    label_len = min(len(label), max(label_min, room - _BAR_MIN - 2))
    text = label if label_len >= len(label) else label[:max(label_len - 1, 0)] + "…"
    bar = min(_BAR_MAX, room - len(text) - 2)
    if bar < 3:
        bar = 0
        text = text[:max(room - 1, 0)] if room - 1 < len(text) else text
    return text, bar, shown


class _Rate:
    """Units per second, smoothed: the mean rate over the first time constant, then an EMA of it."""

    def __init__(self, done: int, start_after: int = 0):
        self.start_after = start_after
        self.origin: tuple[float, int] | None = None
        self.last: tuple[float, int] | None = None
        self.value: float | None = None
        self.observe(done)

    def observe(self, done: int, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        if done < self.start_after:
            return
        if self.origin is None:
            self.origin = self.last = (now, done)
            return
        t0, d0 = self.origin
        lt, ld = self.last
        dt = now - lt
        if dt < 1.0 and self.value is not None:
            return  # sample at most once a second
        if now - t0 < ETA_TIME_CONSTANT_S or self.value is None:
            self.value = (done - d0) / max(now - t0, 1e-9) if now > t0 else None
        else:
            alpha = 1.0 - math.exp(-dt / ETA_TIME_CONSTANT_S)
            self.value += alpha * ((done - ld) / max(dt, 1e-9) - self.value)
        self.last = (now, done)

    def eta(self, done: int, total: int) -> float | None:
        if done >= total:
            return 0.0
        if not self.value or self.value <= 0:
            return None
        return (total - done) / self.value


class ProgressBar:
    """A one-line rich progress bar over ``total`` units, or a silent stand-in when ``enabled`` is false.

    ``fields`` are extra values shown after the times, e.g. ``{"status": ""}`` with
    ``update(status=...)``; a list or tuple value is several parts, dropped from the end when the
    line would not fit. ``eta_after``: units below it do not count in the ETA's rate. Use it as a
    context manager or call :meth:`close`.
    """

    def __init__(self, total: int, label: str, done: int = 0, enabled: bool = True,
                 fields: dict[str, Any] | None = None, transient: bool = False, console=None,
                 eta_after: int = 0):
        self.enabled = bool(enabled) and total > 0
        self._console = console
        self._plain: _PlainLines | None = None
        if not self.enabled:
            return
        from rich.console import Console
        from rich.progress import Progress, ProgressColumn
        from rich.text import Text

        self.fields = dict(fields or {})
        self.total, self.label = total, label
        self._rate = _Rate(done, eta_after)
        if not (console or Console()).is_terminal:
            self._plain = _PlainLines(self, done, console)
            return

        bar = self

        class _Line(ProgressColumn):
            max_refresh = 0.5

            def render(self, task) -> Text:
                return bar.render(task, bar._bar.console.width)

        self._bar = Progress(_Line(), transient=transient, console=console)
        self._task = self._bar.add_task(label, total=total, completed=done)
        self._bar.start()

    def render(self, task, width: int):
        """The line for ``task`` in ``width`` columns (a rich Text)."""
        from rich.text import Text

        done = int(task.completed)
        extras = [part for value in self.fields.values() for part in _parts(value)]
        eta = self._rate.eta(done, self.total) if done >= self._rate.start_after else None
        label, bar, shown = fit_line(self.label, done, self.total, task.elapsed, eta, extras, width)
        line = Text(label)
        if bar:
            filled = int(round(bar * min(done / max(self.total, 1), 1.0)))
            line.append(" ")
            line.append("━" * filled, style="bar.finished" if done >= self.total else "bar.complete")
            line.append("━" * (bar - filled), style="bar.back")
        line.append(f" {done}/{self.total}", style="progress.download")
        line.append(f" {_clock(task.elapsed)}", style="progress.elapsed")
        line.append(f" eta {_clock(eta)}", style="progress.remaining")
        for part in shown:
            line.append(" " + part)
        return line

    def advance(self, n: int = 1) -> None:
        """``n`` more units done."""
        if self._plain is not None:
            self._plain.done += n
            self._rate.observe(self._plain.done)
        elif self.enabled:
            self._bar.advance(self._task, n)
            self._rate.observe(int(self._bar.tasks[0].completed))

    def update(self, completed: int | None = None, **fields: Any) -> None:
        """Set the done count and/or the extra fields."""
        if self.enabled:
            self.fields.update(fields)
            if self._plain is not None:
                self._plain.done = self._plain.done if completed is None else int(completed)
            else:
                self._bar.update(self._task, completed=completed)
            if completed is not None:
                self._rate.observe(int(completed))

    def print(self, text: str) -> None:
        """Print above the bar (plain print when disabled)."""
        if self.enabled and self._plain is None:
            self._bar.console.print(text, markup=False, highlight=False)
        elif self._console is not None:
            self._console.print(text, markup=False, highlight=False)
        else:
            print(text, flush=True)

    def close(self) -> None:
        """Stop drawing (idempotent)."""
        if self.enabled:
            if self._plain is not None:
                self._plain.stop()
            else:
                self._bar.stop()
            self.enabled = False

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _PlainLines:
    """The stand-in for the bar when the output is not a terminal: a line every PLAIN_EVERY_S seconds."""

    def __init__(self, bar: ProgressBar, done: int, console=None):
        self.bar, self.done, self.console = bar, done, console
        self.start = time.monotonic()
        self.printed = 0
        try:
            self.every = max(float(os.environ.get("SENSEI_PROGRESS_EVERY", PLAIN_EVERY_S)), 0.05)
        except ValueError:
            self.every = PLAIN_EVERY_S
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="sensei-progress", daemon=True)
        self._thread.start()

    def line(self) -> str:
        """``label: done/total (pct%) elapsed 0:01:05 eta 0:10:00 rate 1.5/s fields...``"""
        bar, done = self.bar, self.done
        eta = bar._rate.eta(done, bar.total) if done >= bar._rate.start_after else None
        rate = f" rate {bar._rate.value:.3g}/s" if bar._rate.value else ""
        extras = "".join(f" {part}" for value in bar.fields.values() for part in _parts(value))
        return (f"{bar.label}: {done}/{bar.total} ({100 * done / max(bar.total, 1):.0f}%) elapsed "
                f"{_clock(time.monotonic() - self.start)} eta {_clock(eta)}{rate}{extras}")

    def _emit(self) -> None:
        text = self.line()
        if self.console is not None:
            self.console.print(text, markup=False, highlight=False, soft_wrap=True)
        else:
            print(text, flush=True)
        self.printed += 1

    def _loop(self) -> None:
        while not self._stop.wait(self.every):
            self._emit()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        if self.printed:
            self._emit()
