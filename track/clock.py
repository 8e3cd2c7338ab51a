"""Seconds spent in the named stages of a frame (skinning, rasterising, ...), for `track run --profile`."""
from __future__ import annotations

import time
from contextlib import contextmanager


class StageClock:
    """Seconds spent in named stages (skinning, rasterising, ...), summed until ``take()``.
    Stages nest: a stage's time leaves out the stages timed inside it (so the stages of a frame
    add up to its time; "refining" is the local search's own work beyond the energies it asks for)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self._inner: list[float] = []

    @contextmanager
    def __call__(self, stage: str):
        t0 = time.perf_counter()
        self._inner.append(0.0)
        try:
            yield
        finally:
            elapsed = time.perf_counter() - t0
            inner = self._inner.pop()
            self.seconds[stage] = self.seconds.get(stage, 0.0) + elapsed - inner
            if self._inner:
                self._inner[-1] += elapsed

    def take(self) -> dict[str, float]:
        """The sums so far (rounded to 0.1 ms), and start again from zero."""
        out, self.seconds, self._inner = {k: round(v, 4) for k, v in self.seconds.items()}, {}, []
        return out
