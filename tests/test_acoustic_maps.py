"""The one-mode stability maps of WCSPH's acoustic step (benchmarks/acoustic_maps.py)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "acoustic_maps.py"
_SPEC = importlib.util.spec_from_file_location("acoustic_maps", _PATH)
acoustic_maps = importlib.util.module_from_spec(_SPEC)
sys.modules["acoustic_maps"] = acoustic_maps
_SPEC.loader.exec_module(acoustic_maps)


def _radius(w_dt: float, diagonal: float, scheme: str) -> float:
    return acoustic_maps.spectral_radius(acoustic_maps.step_matrix(w_dt, diagonal, scheme))


def test_symplectic_euler_is_neutral_to_w_dt_2_and_grows_past_it() -> None:
    for w_dt in (0.1, 1.0, 1.99):
        assert _radius(w_dt, 1.1, "explicit") == pytest.approx(1.0, abs=1e-9)
    assert _radius(2.01, 1.1, "explicit") > 1.1


@pytest.mark.parametrize("diagonal", [0.5, 1.1, 3.0])
def test_the_scaled_rate_is_the_explicit_step_of_a_softer_liquid(diagonal: float) -> None:
    """Dividing the density rate by 1 + X equals the explicit step with w / sqrt(1 + X)."""
    for w_dt in (0.5, 1.5, 2.5, 3.5):
        softer = w_dt / (1.0 + diagonal) ** 0.5
        assert _radius(w_dt, diagonal, "scaled") == pytest.approx(
            _radius(softer, diagonal, "explicit"), rel=1e-6)


def test_relaxed_sweeps_damp_slow_modes_and_a_plain_sweep_overshoots() -> None:
    assert _radius(0.3, 1.1, "sweep-1-w0.5") < 1.0
    assert _radius(2.0, 1.1, "sweep-1-w0.5") < 1.0
    assert _radius(2.5, 1.1, "sweep-1-w0.5") > 1.0
    assert _radius(1.5, 1.1, "sweep-1-w1.0") > 1.0  # w^2 past the diagonal: over-corrected
    for w_dt in (0.3, 1.0, 2.0, 3.0):  # the lag grows at every frequency
        assert _radius(w_dt, 1.1, "lagged") > 1.0
