"""The scheme configs: defaults, one-line validation errors, overrides, and ``fluid.Liquid``'s
argument checks (none of these builds a solver, so nothing here compiles a kernel)."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import pytest

import fluid
from fluid import PBFConfig, WCSPHConfig

CAVITY = fluid.CupCavity.cylinder(0.035, 0.10)


def _one_line_error(config_class: type, field: str, value: object, **others: object) -> str:
    with pytest.raises(ValueError) as info:
        config_class(**{field: value}, **others)
    message = str(info.value)
    assert "\n" not in message
    assert f"{config_class.__name__}.{field}" in message and repr(value) in message, message
    return message


def test_scheme_defaults_are_the_configs_own() -> None:
    assert fluid.DEFAULT_SCHEME == "wcsph" and fluid.DEFAULT_SCHEME in fluid.SCHEMES
    assert list(fluid.SCHEMES) == ["pbf", "wcsph"]
    pbf, wcsph = PBFConfig(), WCSPHConfig()
    assert (pbf.smoothing_ratio, pbf.xsph_viscosity, pbf.solver_iterations) == (2.0, 0.01, 3)
    assert (wcsph.smoothing_ratio, wcsph.xsph_viscosity, wcsph.density_mode) == (
        2.4, 0.0, "continuity")
    # alpha and delta follow the density mode unless given.
    assert wcsph.effective_artificial_viscosity == 0.01
    assert WCSPHConfig(density_mode="summation").effective_artificial_viscosity == 0.04
    assert wcsph.effective_density_diffusion == 0.1
    assert wcsph.effective_density_resync == "cup_mean"
    assert WCSPHConfig(density_mode="summation").effective_density_resync == "off"
    # WCSPH's substep is also capped by the acoustic CFL condition C h / c (C = 0.65), 4
    # substeps per 10 ms step at the defaults ...
    assert wcsph.substep_cap() == pytest.approx(0.65 * 2.4 * 0.005 / 3.1)
    assert math.ceil(0.01 / wcsph.substep_cap()) == 4
    assert WCSPHConfig(acoustic_courant=0.6, sound_speed=3.0).substep_cap() == pytest.approx(
        0.6 * 2.4 * 0.005 / 3.0)
    # ... and by the viscous one 0.125 (h / 2)^2 / nu, here the tighter one.
    assert WCSPHConfig(viscosity=1e-2).substep_cap() == pytest.approx(
        0.125 * (0.5 * 2.4 * 0.005) ** 2 / 1e-2)
    for scheme in fluid.SCHEMES:
        assert fluid.config_class(scheme).scheme == scheme


@pytest.mark.parametrize("config_class", [PBFConfig, WCSPHConfig])
def test_shared_fields_are_checked(config_class: type) -> None:
    assert "> 0" in _one_line_error(config_class, "particle_spacing", 0.0)
    _one_line_error(config_class, "particle_spacing", math.nan)
    assert "<= 3" in _one_line_error(config_class, "smoothing_ratio", 3.5)
    assert "int >= 1" in _one_line_error(config_class, "max_substeps", 0)
    _one_line_error(config_class, "max_substeps", 2.5)  # a count must be an int
    _one_line_error(config_class, "max_substep_dt", -1e-3)
    _one_line_error(config_class, "vorticity_epsilon", -1.0)
    _one_line_error(config_class, "xsph_viscosity", 1.5)
    _one_line_error(config_class, "rest_speed", -0.1)
    _one_line_error(config_class, "max_boxes", -1)
    assert "or None" in _one_line_error(config_class, "sleep_after", -1.0)
    assert "one of ('auto'" in _one_line_error(config_class, "pair_loops", "quarter")


def test_pbf_fields_are_checked() -> None:
    assert "int >= 1" in _one_line_error(PBFConfig, "solver_iterations", 0)
    _one_line_error(PBFConfig, "relaxation", -0.05)
    _one_line_error(PBFConfig, "scorr_k", math.inf)
    assert "< 1" in _one_line_error(PBFConfig, "scorr_dq", 1.0)
    _one_line_error(PBFConfig, "scorr_n", 2)  # n = 4 is compiled into the kernels
    assert "valid value is water's" in _one_line_error(PBFConfig, "viscosity", 1e-3)
    assert "('iterate', 'start')" in _one_line_error(PBFConfig, "constraint_gradients", "end")
    assert "('none', 'shepard')" in _one_line_error(PBFConfig, "lambda_smoothing", "gauss")


def test_wcsph_fields_are_checked() -> None:
    assert "(m/s)" in _one_line_error(WCSPHConfig, "sound_speed", 0.0)
    _one_line_error(WCSPHConfig, "artificial_viscosity", -0.01)
    assert "> 0 and <= 1" in _one_line_error(WCSPHConfig, "acoustic_courant", 0.0)
    _one_line_error(WCSPHConfig, "acoustic_courant", 1.2)
    assert "kinematic viscosity >= 0" in _one_line_error(WCSPHConfig, "viscosity", -1e-6)
    assert "('continuity', 'summation')" in _one_line_error(WCSPHConfig, "density_mode", "sum")
    assert "('auto', 'half', 'full')" in _one_line_error(WCSPHConfig, "pair_loops", "quarter")
    assert "('cup_mean', 'off')" in _one_line_error(WCSPHConfig, "density_resync", "each")
    assert "setting of" in _one_line_error(WCSPHConfig, "density_resync", "off",
                                           density_mode="summation")
    _one_line_error(WCSPHConfig, "density_diffusion", -0.1)
    assert "setting of" in _one_line_error(WCSPHConfig, "density_diffusion", 0.2,
                                           density_mode="summation")


def test_overrides_replace_fields_and_revalidate() -> None:
    base = WCSPHConfig(sound_speed=8.0)
    tuned = WCSPHConfig.with_overrides(base, viscosity=1e-4)
    assert (tuned.sound_speed, tuned.viscosity) == (8.0, 1e-4)
    assert WCSPHConfig.with_overrides(base) is base
    with pytest.raises(ValueError, match="WCSPHConfig.sound_speed"):
        WCSPHConfig.with_overrides(base, sound_speed=-1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        base.sound_speed = 1.0  # type: ignore[misc]


def test_liquid_rejects_unknown_schemes_and_fields_in_one_line() -> None:
    with pytest.raises(ValueError, match=r"^scheme must be one of \('pbf', 'wcsph'\), got 'sph'$"):
        fluid.Liquid(CAVITY, fill_height=0.05, scheme="sph")
    with pytest.raises(ValueError) as info:
        fluid.Liquid(CAVITY, fill_height=0.05, scheme="pbf", sound_speed=5.0)  # WCSPH's field
    message = str(info.value)
    assert "\n" not in message and "'sound_speed'" in message and "'solver_iterations'" in message
    with pytest.raises(ValueError, match="has no field 'solver_iterations'; valid fields"):
        fluid.Liquid(CAVITY, fill_height=0.05, scheme="wcsph", solver_iterations=4)
    with pytest.raises(ValueError, match="config must be a WCSPHConfig"):
        fluid.Liquid(CAVITY, fill_height=0.05, scheme="wcsph", config=PBFConfig())
    with pytest.raises(ValueError, match=r"choose a scheme with fluid.Liquid"):
        fluid.PBFFluid(CAVITY, fill_height=0.05, scheme="wcsph")


def test_benchmark_variants_parse_into_liquid_arguments() -> None:
    """``validation.solver_options`` reads the benchmarks' ``key=value`` variants: text fields
    stay text, integer fields integers, the rest floats, short names resolved."""
    from fluid import validation

    assert validation.solver_options("base") == {}
    assert validation.solver_options("scheme=wcsph,density_resync=off,sound_speed=3.25") == {
        "scheme": "wcsph", "density_resync": "off", "sound_speed": 3.25}
    assert validation.solver_options("scheme=pbf,iterations=4,density=continuity") == {
        "scheme": "pbf", "solver_iterations": 4, "density_mode": "continuity"}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        validation.solver_options("scheme")


def test_names_and_configs_load_without_taichi() -> None:
    """CLIs read ``fluid.DEFAULT_SCHEME`` / ``SCHEMES`` and check configs at parse time; the
    solver classes (and Taichi) load on first use."""
    code = ("import sys, fluid; fluid.PBFConfig(); fluid.WCSPHConfig(); fluid.DEFAULT_SCHEME; "
            "assert 'taichi' not in sys.modules; fluid.PBFFluid; assert 'taichi' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
