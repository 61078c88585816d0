"""The slosh energy benchmark's split of kinetic energy into a smooth field and particle noise
(pure numpy: the solver only runs in the benchmark)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "slosh_energy.py"
_SPEC = importlib.util.spec_from_file_location("slosh_energy", _PATH)
slosh_energy = importlib.util.module_from_spec(_SPEC)
sys.modules["slosh_energy"] = slosh_energy
_SPEC.loader.exec_module(slosh_energy)

MASS, EDGE = 1.25e-4, 0.01  # kg per particle, m bins


def _particles(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.0, 0.04, size=(n, 3))


def _total(v: np.ndarray) -> float:
    return 0.5 * MASS * float((v**2).sum())


def test_a_uniform_flow_is_all_coherent() -> None:
    x = _particles(2000)
    v = np.tile([0.03, -0.01, 0.02], (len(x), 1))
    coherent, noise = slosh_energy.split_kinetic(x, v, MASS, EDGE)
    assert coherent == pytest.approx(_total(v), rel=1e-9)
    assert abs(noise) < 1e-9 * _total(v)


def test_white_noise_is_all_noise_and_the_parts_add_up() -> None:
    x = _particles(20000)
    v = np.random.default_rng(1).normal(0.0, 0.05, size=x.shape)
    coherent, noise = slosh_energy.split_kinetic(x, v, MASS, EDGE)
    assert coherent + noise == pytest.approx(_total(v), rel=1e-9)
    # Uncorrected, the bin means of ~300 particles would keep 1/300 of the noise as "coherent"
    # whatever its size; corrected, that part averages to zero.
    assert abs(coherent) < 0.002 * _total(v)


def test_a_smooth_flow_under_noise_keeps_its_own_energy() -> None:
    x = _particles(20000)
    smooth = np.stack([np.sin(60 * x[:, 2]), np.zeros(len(x)), np.cos(60 * x[:, 0])], 1) * 0.02
    noisy = smooth + np.random.default_rng(2).normal(0.0, 0.02, size=x.shape)
    coherent, _ = slosh_energy.split_kinetic(x, noisy, MASS, EDGE)
    # The bins average the smooth field over 1 cm, which takes a few percent off at this
    # wavelength (10 cm); the noise, as large as the flow, adds nothing.
    assert coherent == pytest.approx(_total(smooth), rel=0.05)
