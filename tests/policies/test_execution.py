from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from policies.data.action_repr import GRIPPER_OPEN_WIDTH
from policies.runtime.ensemble import TemporalEnsembler
from policies.runtime.executor import AsyncChunkExecutor, ObservationHistory, elapsed_steps


def _gram_schmidt(a1: np.ndarray, a2: np.ndarray) -> np.ndarray:
    b1 = a1 / np.linalg.norm(a1)
    b2 = a2 - b1 * (b1 @ a2)
    return np.concatenate([b1, b2 / np.linalg.norm(b2)])


def test_online_ensemble_equals_offline_weighted_average():
    rng = np.random.default_rng(0)
    horizon, n_chunks, m = 6, 9, 0.3
    chunks = rng.normal(size=(n_chunks, horizon, 10)).astype(np.float32)
    chunks[..., 9] = rng.uniform(0, GRIPPER_OPEN_WIDTH, size=(n_chunks, horizon))
    starts = [0, 1, 2, 4, 5, 6, 7, 9, 10]
    ens = TemporalEnsembler(coefficient=m)
    online = {}
    for step in range(16):
        for c, s in zip(chunks, starts):
            if s == step:
                ens.add(torch.as_tensor(c)[None], s)
        if ens.covers(step):
            online[step] = ens.action(step)[0].numpy()
    for step, got in online.items():
        preds = [c[step - s] for c, s in zip(chunks, starts) if s <= step < s + horizon]
        w = np.array([math.exp(-m * i) for i in range(len(preds))])
        mean = (np.array(preds) * w[:, None]).sum(0) / w.sum()
        np.testing.assert_allclose(got[:3], mean[:3], atol=1e-5)
        np.testing.assert_allclose(got[3:9], _gram_schmidt(mean[3:6], mean[6:9]), atol=1e-5)
        expected_grip = GRIPPER_OPEN_WIDTH if mean[9] >= GRIPPER_OPEN_WIDTH / 2 else 0.0
        assert got[9] == pytest.approx(expected_grip)


def test_ensemble_off_uses_newest_chunk():
    ens = TemporalEnsembler(enabled=False)
    ens.add(torch.zeros(1, 4, 10), 0)
    ens.add(torch.ones(1, 4, 10), 2)
    assert ens.action(1)[0, 0] == 0.0 and ens.action(2)[0, 0] == 1.0


def _fake_infer(calls):
    """Chunks whose x encodes the step each action is for, y the step it was inferred at."""
    def infer(obs_step: int) -> torch.Tensor:
        calls.append(obs_step)
        chunk = torch.zeros(1, 8, 10)
        chunk[0, :, 0] = obs_step + torch.arange(8)
        chunk[0, :, 1] = obs_step
        chunk[0, :, 3] = 1.0  # a valid 6-D rotation (identity columns)
        chunk[0, :, 7] = 1.0
        return chunk
    return infer


def test_elapsed_steps():
    assert elapsed_steps(0.0, 0.05) == 0 and elapsed_steps(0.049, 0.05) == 0
    assert elapsed_steps(0.05, 0.05) == 1 and elapsed_steps(0.12, 0.05) == 2
    with pytest.raises(ValueError):
        elapsed_steps(-1.0, 0.05)


def test_async_executor_drops_exactly_the_elapsed_actions():
    calls: list[int] = []
    executor = AsyncChunkExecutor(_fake_infer(calls), TemporalEnsembler(enabled=False),
                                  control_dt=0.05, latency_s=0.12)
    xs, ys = [], []
    for step in range(12):
        action = executor.step(step, step)
        xs.append(float(action[0, 0]))
        ys.append(float(action[0, 1]))
    # Every executed action is the one planned for its own step: nothing shifted in time.
    assert xs == list(range(12))
    # The first chunk is waited for; later ones start right after the previous is released
    # and arrive 2 steps (0.12 s at 20 Hz) later, their 2 stale actions dropped.
    assert calls == [0, 1, 3, 5, 7, 9, 11]
    assert executor.dropped == [0, 2, 2, 2, 2, 2]
    assert ys == [0, 0, 0, 1, 1, 3, 3, 5, 5, 7, 7, 9]


def test_synchronous_executor_drops_nothing():
    calls: list[int] = []
    executor = AsyncChunkExecutor(_fake_infer(calls), TemporalEnsembler(), control_dt=0.05,
                                  latency_s=0.5, asynchronous=False, replan_every=4)
    xs = [float(executor.step(s, s)[0, 0]) for s in range(9)]
    assert xs == list(range(9)) and calls == [0, 4, 8] and set(executor.dropped) == {0}


def test_observation_history_pads_with_the_first_observation():
    history = ObservationHistory(3)
    history.push(torch.tensor([[1.0]]))
    assert history.stacked().flatten().tolist() == [1.0, 1.0, 1.0]
    history.push(torch.tensor([[2.0]]))
    assert history.stacked().flatten().tolist() == [1.0, 1.0, 2.0]
