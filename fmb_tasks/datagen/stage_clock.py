"""Wall-clock seconds per named stage, summed over an episode (for the generation logs and the
throughput benchmark)."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager


class StageClock:
    """``with clock("planning"): ...`` adds the block's wall time to ``clock.seconds``."""

    def __init__(self) -> None:
        self.seconds: Counter[str] = Counter()

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] += time.perf_counter() - start

    def take(self) -> dict[str, float]:
        """The sums so far, rounded to ms, and a fresh start."""
        out = {k: round(v, 3) for k, v in self.seconds.items()}
        self.seconds = Counter()
        return out
