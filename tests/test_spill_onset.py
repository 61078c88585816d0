"""Static tilt against geometry: the spill-onset formula, and the liquid of each cup family
holding everything until its equilibrium surface reaches the rim."""

from __future__ import annotations

import math

import numpy as np
import pytest

import fluid
from fluid import validation
from fmb_tasks.assets.cups import CUP_FAMILIES, build_cup_asset, sample_cup_params
from fmb_tasks.envs.liquid import cavity_of
from fmb_tasks.splits import FILL_FRACTION_RANGE

SPACING = 0.005  # m, the env's default resolution
# Under the onset a quicker tilt is the harder case (it sloshes more); a second past the ramp
# holds the surface through its first overshoots, which come within a slosh period (0.25 s).
BELOW_ONSET_TILT = {"ramp_seconds": 1.0, "hold_seconds": 1.0}


def test_onset_and_loss_match_the_cylinder_formulas() -> None:
    radius, rim, fill = 0.035, 0.10, 0.06
    cavity = fluid.CupCavity.cylinder(radius, rim)
    onset = validation.spill_onset_deg(cavity, fill)
    assert onset == pytest.approx(math.degrees(math.atan((rim - fill) / radius)), abs=1e-6)
    assert validation.spill_fraction_expected(cavity, fill, math.radians(onset - 1)) == 0.0
    # Past the onset, before the surface reaches the floor, a cylinder keeps the volume under
    # the plane through the low rim point: pi R^2 (H - R tan(theta)).
    theta = math.radians(55.0)
    kept = math.pi * radius**2 * (rim - radius * math.tan(theta))
    expected = 1 - kept / (math.pi * radius**2 * fill)
    assert validation.spill_fraction_expected(cavity, fill, theta) == pytest.approx(expected,
                                                                                    rel=1e-3)
    # A surface held 5 mm (vertically) over the low rim point keeps 5 mm / cos(theta) more
    # along the axis, less the sliver that would stand above the rim by the lip: over the
    # strip u = x + R in [0, a], a = head / sin(theta), it is (a - u) tan(theta) high across
    # the chord 2 sqrt(2 R u - u^2) (integrated over x here, where the helper slices z).
    head = 0.005
    a = head / math.sin(theta)
    u = np.linspace(0.0, a, 200_001)
    trapezoid = getattr(np, "trapezoid", None) or np.trapz  # renamed in numpy 2
    sliver = math.tan(theta) * trapezoid((a - u) * 2 * np.sqrt(2 * radius * u - u * u), u)
    kept += math.pi * radius**2 * head / math.cos(theta) - sliver
    assert validation.spill_fraction_expected(cavity, fill, theta, head=head) == pytest.approx(
        1 - kept / (math.pi * radius**2 * fill), rel=1e-3)


def _family_cups() -> list[tuple[str, fluid.CupCavity, float, float]]:
    """(family, cavity, floor z, fill) of each family's first train cup at the highest fill."""
    cups = []
    for family in CUP_FAMILIES:
        asset = build_cup_asset(sample_cup_params(family, np.random.default_rng(0), "train"))
        cavity = cavity_of(asset)
        cups.append((family, cavity, asset.cavity_floor_z,
                     FILL_FRACTION_RANGE[1] * cavity.rim_height))
    return cups


def _solver(cups: list, **options) -> fluid.LiquidSolver:
    capacity = max(len(c.lattice_fill(f, SPACING)) for _, c, _, f in cups)
    return fluid.Liquid(cups[0][1], fill_height=cups[0][3], cavity_offset=cups[0][2],
                        particle_spacing=SPACING, particle_capacity=capacity,
                        profile_capacity=256, **options)


def test_every_cup_family_holds_its_liquid_below_the_onset() -> None:
    """The first train cup of each family at the splits' highest fill, tilted slowly to 5 deg
    under its geometric onset and held: nothing spills (``benchmarks/spill_onset.py`` prints
    the whole table, and the loss past the onset)."""
    cups = _family_cups()
    sim = _solver(cups)
    for family, cavity, floor, fill in cups:
        onset = validation.spill_onset_deg(cavity, fill)
        assert 30 < onset < 60, (family, onset)
        sim.set_cavities(cavity, floor)
        validation.settle(sim, 0.5, fill_height=fill)
        assert validation.static_tilt_spill(sim, onset - 5.0, **BELOW_ONSET_TILT) == 0.0, family


def test_wcsph_loses_what_geometry_allows_past_the_onset() -> None:
    """The "wcsph" liquid in every family's cup: nothing spills 5 deg under the onset, and
    10 deg past it the cup loses what geometry predicts for a surface held at most 1.4
    particle spacings above the lip, and no more than geometry itself.

    A particle liquid keeps its top layer about a spacing over the lip (measured 1.0-1.25
    spacings; the loss converges to geometry as the spacing shrinks, ``docs/liquid.md``).
    The bound fails PBF, which spreads and loses 27-35% where geometry gives 18-22%, and
    WCSPH with summed density, whose zero-pressure surface layer stops the pour 1.3-1.5
    spacings over the lip (over 1.4 in four of the five cups)."""
    cups = _family_cups()
    sim = _solver(cups, scheme="wcsph")
    for family, cavity, floor, fill in cups:
        onset = validation.spill_onset_deg(cavity, fill)
        sim.set_cavities(cavity, floor)
        validation.settle(sim, 0.5, fill_height=fill)
        assert validation.static_tilt_spill(sim, onset - 5.0, **BELOW_ONSET_TILT) == 0.0, family
        over = math.radians(onset + 10.0)
        geometry = validation.spill_fraction_expected(cavity, fill, over)
        resolved = validation.spill_fraction_expected(cavity, fill, over, head=1.4 * SPACING)
        validation.settle(sim, 0.5, fill_height=fill)
        spilled = validation.static_tilt_spill(sim, onset + 10.0)
        assert resolved <= spilled <= geometry, (family, resolved, spilled, geometry)
