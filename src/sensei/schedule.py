"""When the loop does something besides stepping: schedules over the env step count (after
danijar/dreamerv3's ``embodied/core/when.py``). Each starts from a step count, so a resumed run
builds them from the checkpoint's count and goes on from there."""

from __future__ import annotations


class Every:
    """Due ``every`` env steps, counted from ``start``; 0 is never.

    The step count moves by ``env.num_envs`` at a time, so it may pass a due step: ``anchored``
    keeps the due steps at ``start + k * every`` (evaluation, open-loop pictures), else the next one
    is ``every`` steps after the step it was due at (metrics records, checkpoints).
    """

    def __init__(self, every: int, start: int = 0, anchored: bool = False):
        self.every, self.anchored = int(every), anchored
        self.next = start + self.every

    def __call__(self, step: int) -> bool:
        """Whether something is due at ``step`` (then the next due step is set)."""
        if self.every <= 0 or step < self.next:
            return False
        self.next = self.next + self.every if self.anchored else step + self.every
        return True


class Ratio:
    """Updates per env step: after ``start`` steps, ``ratio`` replayed steps per env step in updates of
    ``per`` replayed steps each (``agent.train_ratio``, batch_size x batch_length)."""

    def __init__(self, ratio: float, per: int, start: int = 0):
        self.ratio, self.per, self.start = ratio, per, start

    def total(self, steps: int) -> int:
        """The updates a run of ``steps`` env steps does in all."""
        return self(steps, 0)

    def __call__(self, step: int, done: int) -> int:
        """How many updates are due at env ``step`` with ``done`` updates done so far."""
        if step < self.start:
            return 0
        return max(0, int((step - self.start) * self.ratio / self.per) - done)
