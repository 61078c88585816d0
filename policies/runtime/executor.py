"""Run-time queues: observation history, and latency-aware asynchronous chunk execution with
its settings (:class:`ExecutionConfig`, which checkpoints carry and callers may override).

In a real deployment the next chunk is inferred while the current one executes; when it
arrives, the actions for control steps that passed during inference are stale and dropped,
the rest are ensembled with the overlapping predictions. The simulator is stepped by the same
process, so here inference runs synchronously but its result is *released* only after the
number of control steps the inference took (measured wall-clock latency, or a configured one,
divided by the control period): the executed actions are the same as with a truly concurrent
robot at that latency, and a configured latency makes runs reproducible.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from policies.runtime.ensemble import TemporalEnsembler


@dataclass
class ExecutionConfig:
    """How chunks are executed at run time (overridable when loading a checkpoint)."""

    ensemble: bool = True  # temporal ensembling (off = the "w/o Ensemble" ablation)
    ensemble_coefficient: float = 0.01  # m in w_i = exp(-m i), i = 0 the oldest prediction
    asynchronous: bool = True  # latency-aware asynchronous execution
    latency_s: float | None = None  # None: measured per inference; a number: reproducible
    replan_every: int = 1  # steps between inference starts (at least the latency)
    control_dt: float = 0.05  # s; the env's 20 Hz control
    # DDIM steps per inference; None: the model's diffusion config (num_inference_steps)
    num_inference_steps: int | None = None


def check_execution_overrides(overrides: dict[str, Any], also_valid: tuple[str, ...] = ()
                              ) -> None:
    """Raise naming the valid keys if ``overrides`` holds a key that is not an
    :class:`ExecutionConfig` field (or one of the caller's own ``also_valid`` options)."""
    valid = [f.name for f in dataclasses.fields(ExecutionConfig)]
    unknown = sorted(set(overrides) - set(valid))
    if unknown:
        raise ValueError(f"unknown execution overrides {unknown}; valid: "
                         f"{valid + list(also_valid)}")


class ObservationHistory:
    """The last ``length`` values of a tensor stream; starts filled with the first value
    (matching the training samples, whose histories repeat the episode's first step)."""

    def __init__(self, length: int) -> None:
        if length < 1:
            raise ValueError(f"history length must be >= 1, got {length}")
        self.length = length
        self._items: deque[torch.Tensor] = deque(maxlen=length)

    def reset(self) -> None:
        self._items.clear()

    def push(self, value: torch.Tensor) -> None:
        if not self._items:
            self._items.extend([value] * self.length)
        else:
            self._items.append(value)

    def stacked(self) -> torch.Tensor:
        """(B, length, ...) oldest first."""
        if not self._items:
            raise RuntimeError("observation history is empty; push an observation first")
        return torch.stack(list(self._items), dim=1)


def elapsed_steps(latency_s: float, control_dt: float) -> int:
    """Control steps that pass entirely during an inference of ``latency_s``: their actions are
    stale. An inference shorter than one period still serves the current step."""
    if latency_s < 0:
        raise ValueError(f"latency must be >= 0 s, got {latency_s}")
    return int(math.floor(latency_s / control_dt + 1e-9))


class AsyncChunkExecutor:
    """Turns a chunk predictor into one action per control step.

    ``infer(obs)`` returns a (B, H, D) chunk whose first action is for the step of ``obs``.
    ``latency_s=None`` uses the measured wall-clock time of each inference; a number fixes it.
    ``asynchronous=False`` is the plain synchronous scheme: the robot waits for every chunk
    (no actions dropped). A new inference starts as soon as the previous result is released
    and at least ``replan_every`` steps have passed since the previous start.
    """

    def __init__(self, infer: Callable[[object], torch.Tensor], ensembler: TemporalEnsembler,
                 control_dt: float, latency_s: float | None = None, asynchronous: bool = True,
                 replan_every: int = 1) -> None:
        if replan_every < 1:
            raise ValueError(f"replan_every must be >= 1, got {replan_every}")
        self.infer, self.ensembler, self.control_dt = infer, ensembler, control_dt
        self.latency_s, self.asynchronous, self.replan_every = latency_s, asynchronous, replan_every
        self.reset()

    def reset(self) -> None:
        self.ensembler.reset()
        self._pending: tuple[int, int, torch.Tensor] | None = None  # (start, release, chunk)
        self._last_start: int | None = None
        self._last_action: torch.Tensor | None = None
        self.latencies: list[float] = []
        self.dropped: list[int] = []  # actions dropped per released chunk

    def _run_inference(self, obs: object) -> tuple[torch.Tensor, float]:
        begin = time.perf_counter()
        chunk = self.infer(obs)
        measured = time.perf_counter() - begin
        self.latencies.append(measured)
        return chunk, measured if self.latency_s is None else self.latency_s

    def _release(self, step: int) -> None:
        start, release, chunk = self._pending
        drop = min(step - start, chunk.shape[1])
        self.dropped.append(drop)
        if drop < chunk.shape[1]:
            self.ensembler.add(chunk[:, drop:], start + drop)
        self._pending = None

    def step(self, obs: object, step: int) -> torch.Tensor:
        """The (B, D) action to execute at control step ``step`` given its observation."""
        if self._pending is not None and step >= self._pending[1]:
            self._release(step)
        due = self._last_start is None or step - self._last_start >= self.replan_every
        if self._pending is None and (due or not self.ensembler.covers(step)):
            chunk, latency = self._run_inference(obs)
            self._last_start = step
            delay = elapsed_steps(latency, self.control_dt) if self.asynchronous else 0
            # Nothing to execute yet (episode start, or a chunk ran out): the robot waits for
            # this chunk, so no step passes and nothing is dropped.
            if not self.ensembler.covers(step) and self._last_action is None:
                delay = 0
            self._pending = (step, step + delay, chunk)
            if delay == 0:
                self._release(step)
        if self.ensembler.covers(step):
            self._last_action = self.ensembler.action(step)
        # Otherwise hold the last command until a chunk covers this step again.
        return self._last_action
