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


def test_every_cup_family_holds_its_liquid_below_the_onset() -> None:
    """The first train cup of each family at the splits' highest fill, tilted slowly to 5 deg
    under its geometric onset and held: nothing spills (``benchmarks/spill_onset.py`` prints
    the whole table, and the loss past the onset)."""
    cups = []
    for family in CUP_FAMILIES:
        asset = build_cup_asset(sample_cup_params(family, np.random.default_rng(0), "train"))
        cavity = cavity_of(asset)
        cups.append((family, cavity, asset.cavity_floor_z,
                     FILL_FRACTION_RANGE[1] * cavity.rim_height))
    capacity = max(len(c.lattice_fill(f, 0.005)) for _, c, _, f in cups)
    sim = fluid.PBFFluid(cups[0][1], fill_height=cups[0][3], cavity_offset=cups[0][2],
                         particle_capacity=capacity, profile_capacity=256)
    for family, cavity, floor, fill in cups:
        onset = validation.spill_onset_deg(cavity, fill)
        assert 30 < onset < 60, (family, onset)
        sim.set_cavities(cavity, floor)
        validation.settle(sim, 0.5, fill_height=fill)
        assert validation.static_tilt_spill(sim, onset - 5.0) == 0.0, family
