"""One progress bar for every long phase (training, annotation, distillation, relabelling, env checks)."""

from __future__ import annotations

from typing import Any


class ProgressBar:
    """A rich progress bar over ``total`` units, or a silent stand-in when ``enabled`` is false.

    ``fields`` are extra columns shown after the bar, e.g. ``{"status": "{task.fields[status]}"}``
    with ``update(status=...)``; ``rate`` adds a units-per-second column. Use it as a context
    manager or call :meth:`close`.
    """

    def __init__(self, total: int, label: str, done: int = 0, enabled: bool = True,
                 fields: dict[str, Any] | None = None, transient: bool = False, console=None):
        self.enabled = bool(enabled) and total > 0
        self._console = console
        if not self.enabled:
            return
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                   TimeRemainingColumn)

        fields = dict(fields or {})
        columns = [TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   TimeRemainingColumn(), *(TextColumn(f"{{task.fields[{name}]}}") for name in fields)]
        self._bar = Progress(*columns, transient=transient, console=console)
        self._task = self._bar.add_task(label, total=total, completed=done, **fields)
        self._bar.start()

    def advance(self, n: int = 1) -> None:
        """``n`` more units done."""
        if self.enabled:
            self._bar.advance(self._task, n)

    def update(self, completed: int | None = None, **fields: Any) -> None:
        """Set the done count and/or the extra columns."""
        if self.enabled:
            self._bar.update(self._task, completed=completed, **fields)

    def print(self, text: str) -> None:
        """Print above the bar (plain print when disabled)."""
        if self.enabled:
            self._bar.console.print(text, markup=False, highlight=False)
        elif self._console is not None:
            self._console.print(text, markup=False, highlight=False)
        else:
            print(text, flush=True)

    def close(self) -> None:
        """Stop drawing (idempotent)."""
        if self.enabled:
            self._bar.stop()
            self.enabled = False

    def __enter__(self) -> "ProgressBar":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
