"""The "wcsph" scheme against linear sloshing theory on three cylinders, and its robustness.

Tolerances are the liquid-fidelity targets: first mode within 5% of w^2 = g k tanh(k d),
damping ratio under 0.05 (water's is about 0.01), steady-acceleration surface within 1 deg of
atan(a / g), the cup feeling -m a, all stepped at the env's 10 ms.  The PBF scheme misses them
at this resolution (mode 5-8% fast, surface 1.6-2.7 deg short, zeta 0.19-0.27 in 2.5-3.5 cm
cups; ``docs/liquid.md``), so these tests are specific to the pressure-force scheme.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import fluid
from fluid import validation
from fluid.particles import IN_CUP, SPILLED

SPACING = 0.005  # m, the env's default resolution
DT = validation.HOST_DT  # s, the env's physics step
CUPS = [(0.025, 0.06), (0.035, 0.07), (0.04, 0.09)]  # (inner radius, fill) in m


def _cavity(radius: float, fill: float) -> fluid.CupCavity:
    return fluid.CupCavity.cylinder(radius=radius, height=fill + 0.05, wall_thickness=0.003)


@pytest.fixture(scope="module")
def wcsph() -> fluid.WCSPHFluid:
    """One solver (one compile) sized for the largest cup; the tests swap cups in."""
    big = _cavity(*CUPS[-1])
    capacity = len(big.lattice_fill(CUPS[-1][1], SPACING))
    return fluid.WCSPHFluid(big, num_envs=1, fill_height=CUPS[-1][1], particle_spacing=SPACING,
                            cavity_offset=0.004, particle_capacity=capacity,
                            profile_capacity=64)


def _settle(sim: fluid.WCSPHFluid, radius: float, fill: float, seconds: float = 1.0,
            rim: float | None = None) -> None:
    sim.set_cavities(_cavity(radius, fill) if rim is None else _cavity(radius, rim - 0.05),
                     0.004)
    validation.settle(sim, seconds, DT, fill_height=fill)


@pytest.mark.parametrize("radius,fill", CUPS)
def test_first_mode_damping_and_surface_tilt_follow_theory(wcsph, radius, fill) -> None:
    _settle(wcsph, radius, fill)
    decay = validation.free_decay(wcsph, radius, amplitude=0.005, seconds=1.5, dt=DT)
    assert decay.clean, decay
    assert abs(decay.frequency_hz / decay.theory_hz - 1) < 0.05, decay
    assert 0 < decay.damping_ratio < 0.05, decay
    a = 2.0
    # One reading spreads by about a degree here: the mean of three fills.
    readings = validation.steady_tilts(wcsph, radius, a, DT, fills=3, fill_height=fill)
    tilts = [tilt for tilt, _ in readings]
    assert abs(np.mean(tilts) - validation.surface_tilt_deg(a)) < 1.0, tilts
    force_x = readings[0][1]
    mass = float(wcsph.liquid_mass()[0])
    assert abs(force_x + mass * a) < 0.05 * mass * a, (force_x, -mass * a)
    assert wcsph.spilled_fraction()[0] == 0.0


def test_the_column_stands_where_the_equation_of_state_puts_it(wcsph) -> None:
    """At rest the 4 / 9 cm column's mean particle height is the equation of state's: with
    rho / rho_0 = 1 + g (H - z) / c^2 (eps = g H / c^2) twice the mean height is H (1 - 2 eps
    / 3).  The "cup_mean" resync holds it there; the first-order density rise alone lets the
    column sink about 4 points further within 3 s (``docs/liquid.md``)."""
    radius, fill = CUPS[-1]
    wcsph.set_cavities(_cavity(radius, fill), 0.004)
    pose = np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])
    wcsph.reset(pose, fill_height=fill)
    n0 = int(wcsph.num_active()[0])
    height = n0 * SPACING**3 / (math.pi * radius**2)  # volume / cross-section
    eps = validation.GRAVITY * height / wcsph.config.sound_speed**2
    for _ in range(300):
        wcsph.step(pose, DT)
    z = wcsph.positions()[0][:n0, 2] - 0.004
    assert abs(2.0 * z.mean() / height - (1.0 - 2.0 * eps / 3.0)) < 0.02, (z.mean(), height)
    assert wcsph.spilled_fraction()[0] == 0.0


def test_carried_gently_it_keeps_its_liquid_and_tipped_over_it_pours(wcsph) -> None:
    """A smooth 10 cm carry in 1 s spills nothing; turned 150 deg in 0.5 s, most of the
    liquid pours out and comes to rest on the floor plane (the PBF test's protocol)."""
    radius, fill = CUPS[1]
    _settle(wcsph, radius, fill, seconds=0.5)
    wcsph.set_obstacles(np.zeros((1, 0, 6)), floor_height=-0.2)
    try:
        for k in range(100):
            t = (k + 1) * DT
            wcsph.step(np.array([[0.05 * (1 - math.cos(math.pi * t)), 0.0, 0.0,
                                  1.0, 0.0, 0.0, 0.0]]), DT)
        assert wcsph.spilled_fraction()[0] == 0.0
        m0 = float(wcsph.liquid_mass()[0])
        for k in range(90):
            q = fluid.axis_angle_quat([1, 0, 0], math.radians(150) * min((k + 1) * DT / 0.5, 1))
            wcsph.step(np.concatenate([[0.1, 0.0, 0.0], q])[None], DT)
        assert wcsph.spilled_fraction()[0] > 0.6, wcsph.spilled_fraction()
        assert wcsph.liquid_mass()[0] < 0.4 * m0
        assert np.nanmin(wcsph.positions()[0][:, 2]) >= -0.2 - 1e-4
    finally:
        wcsph.set_obstacles(np.zeros((1, 0, 6)), floor_height=-1e3)


def test_settles_and_holds_through_a_hard_shake(wcsph) -> None:
    radius, fill = 0.035, 0.03  # the PBF shake test's cup: 7 cm of freeboard
    _settle(wcsph, radius, fill, rim=0.10)
    n0 = int(wcsph.num_active()[0])
    # A weakly compressible liquid never comes fully to rest: its particles keep an acoustic
    # jitter. With the integrated density it is PBF's (about 0.02 m/s on average); the summed
    # density's zero-pressure surface layer kept it at about 0.09.
    assert float(np.linalg.norm(wcsph.velocities()[0][:n0], axis=1).mean()) < 0.05
    cavity = wcsph.cavities[0]
    worst = -1.0
    left = np.zeros(n0, bool)
    for k in range(120):
        t = (k + 1) * DT
        # 2 cm at 2 Hz (3 m/s^2) and +-0.25 rad at 1.5 Hz about y, enveloped over 0.2 s.
        env = 0.5 * (1 - math.cos(math.pi * min(t / 0.2, 1.0)))
        q = fluid.axis_angle_quat([0, 1, 0], env * 0.25 * math.sin(2 * math.pi * 1.5 * t))
        pose = np.concatenate([[env * 0.02 * math.sin(2 * math.pi * 2 * t), 0.0, 0.0], q])[None]
        wcsph.step(pose, DT)
        # A full candidate list drops pairs (the wider kernel reaches more sites).
        assert wcsph.grid.candidate_count.to_numpy().max() < wcsph.grid.prm.max_candidates - 1
        x = wcsph.positions()[0][:n0]
        assert np.isfinite(x).all()
        local = (x - pose[0, :3]) @ fluid.quat_to_matrix(q)
        local[:, 2] -= 0.004
        states = wcsph.particle_states()[0][:n0]
        # A particle leaves the cup over its rim, never through a wall ...
        newly = (states == SPILLED) & ~left
        assert (local[newly, 2] > cavity.rim_height - SPACING).all(), local[newly]
        left |= newly
        inside = states == IN_CUP
        worst = max(worst, float(cavity.sdf(local[inside], open_top=True).max()))
    assert worst < 1e-4, worst  # ... and every one in it stays inside the cavity
    # Stepped at the env's 10 ms (the cup's velocity jumps once a step), the shake throws a
    # droplet over the rim, 1 of 924 particles; at 5 ms it threw none.
    assert left.sum() <= 2, int(left.sum())


def test_scheme_choices_are_checked() -> None:
    cav = _cavity(0.035, 0.05)
    with pytest.raises(ValueError, match=r"scheme must be one of \('pbf', 'wcsph'\)"):
        fluid.Liquid(cav, fill_height=0.05, scheme="sph")
    with pytest.raises(ValueError, match=r"pair_loops must be one of \('auto', 'half', 'full'\)"):
        fluid.Liquid(cav, fill_height=0.05, scheme="wcsph", pair_loops="quarter")
    with pytest.raises(ValueError, match=r"density_mode must be one of \('continuity', "
                                         r"'summation'\)"):
        fluid.Liquid(cav, fill_height=0.05, scheme="wcsph", density_mode="sum")
    # PBF projects onto the summed density: its config has no density mode.
    with pytest.raises(ValueError, match="PBFConfig .* has no field 'density_mode'"):
        fluid.Liquid(cav, fill_height=0.05, scheme="pbf", density_mode="continuity")
    with pytest.raises(ValueError, match="density_diffusion is a setting of"):
        fluid.Liquid(cav, fill_height=0.05, scheme="wcsph", density_mode="summation",
                     density_diffusion=0.2)


def test_liquid_with_scheme_wcsph_steps_as_the_class(wcsph) -> None:
    """``fluid.Liquid(..., scheme="wcsph")`` is a ``WCSPHFluid`` with the same config, and the
    two step bit for bit under a moving cup."""
    big = _cavity(*CUPS[-1])
    twin = fluid.Liquid(big, num_envs=1, fill_height=CUPS[-1][1], particle_spacing=SPACING,
                        cavity_offset=0.004, scheme="wcsph", particle_capacity=wcsph.P,
                        profile_capacity=64)
    assert type(twin) is fluid.WCSPHFluid and twin.config == wcsph.config
    radius, fill = CUPS[1]
    for sim in (wcsph, twin):
        sim.set_cavities(_cavity(radius, fill), 0.004)
        sim.reset(np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]]), fill_height=fill)
    for k in range(5):
        pose = np.array([[0.01 * math.sin(2 * math.pi * 2 * (k + 1) * DT), 0.0, 0.0,
                          1.0, 0.0, 0.0, 0.0]])
        for sim in (wcsph, twin):
            sim.step(pose, DT)
    for key, value in wcsph.state_dict().items():
        np.testing.assert_array_equal(twin.state_dict()[key], value, err_msg=key)


def test_integrated_density_starts_hydrostatic_and_resumes_exactly(wcsph) -> None:
    """The continuity density is state: a reset starts it at rho_0 (1 + g depth / c^2), so
    the column neither collapses nor springs up, and a run resumed from ``state_dict`` (which
    carries it, the wall's part and the cups' velocity) repeats the original bit for bit,
    here under an accelerating cup, whose acceleration the density diffusion reads."""
    radius, fill = 0.035, 0.07
    wcsph.set_cavities(_cavity(radius, fill), 0.004)
    wcsph.reset(np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]]), fill_height=fill)
    n0 = int(wcsph.num_active()[0])
    local_z = wcsph.positions()[0][:n0, 2] - 0.004
    c2 = wcsph.config.sound_speed**2
    expected = 1.0 + validation.GRAVITY * (fill - local_z) / c2
    np.testing.assert_allclose(wcsph.state_dict()["density"][0, :n0], expected, atol=1e-6)
    validation.settle(wcsph, 0.2, DT, fill_height=fill)
    density = wcsph.state_dict()["density"][0, :n0]
    local_z = wcsph.positions()[0][:n0, 2] - 0.004
    # Pressure reaches the top layer: no kernel-deep band at rest density.
    assert density[local_z > fill - 0.008].mean() > 1.0 + 0.5 * validation.GRAVITY * 0.0025 / c2
    poses = [np.array([[0.5 * 3.0 * (k * DT) ** 2, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])
             for k in range(1, 9)]  # 3 m/s^2 from rest
    for pose in poses[:4]:
        wcsph.step(pose, DT)
    saved = wcsph.state_dict()
    for pose in poses[4:]:
        wcsph.step(pose, DT)
    reference = wcsph.positions(), wcsph.state_dict()["density"]
    wcsph.load_state_dict(saved)
    for pose in poses[4:]:
        wcsph.step(pose, DT)
    np.testing.assert_array_equal(wcsph.positions(), reference[0])
    np.testing.assert_array_equal(wcsph.state_dict()["density"], reference[1])
    # Each particle stands for m / rho: s^3 / rho~ of its integrated density.
    volumes = wcsph.particle_volumes()[0]
    np.testing.assert_allclose(volumes[:n0], SPACING**3 / reference[1][0, :n0], rtol=1e-6)
    assert np.isnan(volumes[n0:]).all()


def _compressed_column(radius: float, fill: float, slope: float, c: float):
    """Equal-mass particles of a liquid at rho~ = 1 + g depth / c^2 under the surface
    z = fill + slope x: uniform in the mass coordinate m(z) = int_0^z rho~ (a column of height
    h holds m(h) = h + g h^2 / (2 c^2)), placed at the z of their m.  Returns the positions,
    each particle's volume and their rest volume (m^3)."""
    g = validation.GRAVITY
    rng = np.random.default_rng(0)
    x = rng.uniform(-radius, radius, (400_000, 3))
    height = fill + slope * x[:, 0]
    column_mass = height + g * height**2 / (2 * c**2)
    m = rng.uniform(0.0, column_mass.max(), len(x))
    in_disc = np.hypot(x[:, 0], x[:, 1]) < radius
    mass_volume = np.pi * radius**2 * column_mass[in_disc].mean()  # the liquid's rest volume
    keep = in_disc & (m < column_mass)
    x, height, m = x[keep], height[keep], m[keep]
    z = m.copy()
    for _ in range(20):  # Newton on m(z) = z + g (h z - z^2 / 2) / c^2
        z -= (z + g * (height * z - z**2 / 2) / c**2 - m) / (1.0 + g * (height - z) / c**2)
    x[:, 2] = z
    rest_volume = mass_volume / len(x)
    return x, rest_volume / (1.0 + g * (height - z) / c**2), rest_volume


def test_surface_slope_counts_volume_not_particles() -> None:
    """A compressible column under a tilted surface holds more particles per height where it
    is deep: counting them overstates the slope by about 1 + g H / c^2, and weighting each by
    its volume m / rho recovers the incompressible liquid's slope."""
    radius, spacing, slope, fill = 0.035, 0.005, -0.2, 0.07
    x, volumes, _ = _compressed_column(radius, fill, slope, c=1e6)  # incompressible
    reference = validation.column_slope(x, radius, spacing, volumes)
    x, volumes, rest_volume = _compressed_column(radius, fill, slope, c=2.0)
    weighted = validation.column_slope(x, radius, spacing, volumes)
    counted = validation.column_slope(x, radius, spacing, np.full(len(x), rest_volume))
    assert abs(weighted / reference - 1) < 0.01, (weighted, reference)
    bias = 1 + validation.GRAVITY * fill / 2.0**2
    assert abs(counted / reference / bias - 1) < 0.03, (counted / reference, bias)


@pytest.fixture(scope="module")
def viscous_wcsph(wcsph) -> fluid.WCSPHFluid:
    """The ``wcsph`` fixture's solver with an oil's viscosity, 1e-3 m^2/s."""
    big = _cavity(*CUPS[-1])
    return fluid.Liquid(big, num_envs=1, fill_height=CUPS[-1][1], particle_spacing=SPACING,
                        cavity_offset=0.004, scheme="wcsph", particle_capacity=wcsph.P,
                        profile_capacity=64, viscosity=1.0e-3)


def test_laminar_viscosity_is_the_laplacian_in_the_bulk(wcsph, viscous_wcsph) -> None:
    """The laminar term accelerates the liquid by nu laplacian(v): on the sheared swirl
    v = r cos(pi z / d) e_theta, -nu (pi / d)^2 v, in the bulk (two kernel radii from every
    boundary). One substep from the same state in two solvers that differ only in nu isolates
    it. Near a boundary the kernel is cut off and the term is not consistent (it drags even a
    rigid rotation; ``docs/liquid.md``)."""
    radius, fill = CUPS[-1]  # the widest bulk
    dt = 2.0e-4  # one substep
    pose = np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])
    # A settled liquid: the seeding's rings are not symmetric about each particle, and on them
    # the term's first-order error swamps the Laplacian (after 0.5 s at rest the ratio below
    # reads 0.80, after 1 s 1.00).
    _settle(wcsph, radius, fill, seconds=1.0)
    state = wcsph.state_dict()
    x = state["positions"][0].astype(np.float64)
    active = state["active"][0]
    floor = float(x[active, 2].min()) - 0.5 * SPACING
    k = math.pi / fill
    swirl = np.cos(k * (x[:, 2] - floor))[:, None] * np.stack(
        [-x[:, 1], x[:, 0], np.zeros(len(x))], axis=1)
    state["velocities"][0] = swirl.astype(np.float32)
    updated = []
    for sim in (wcsph, viscous_wcsph):
        sim.set_cavities(_cavity(radius, fill), 0.004)
        sim.reset(pose, fill_height=fill)
        sim.load_state_dict(state)
        sim.step(pose, dt)
        assert sim.last_num_substeps == 1
        updated.append(sim.state_dict()["velocities"][0].astype(np.float64))
    acceleration = (updated[1] - updated[0]) / dt
    expected = -(1.0e-3 - fluid.WATER_VISCOSITY) * k**2 * swirl
    h = wcsph.h
    r, z = np.hypot(x[:, 0], x[:, 1]), x[:, 2] - floor
    bulk = active & (r < radius - 2 * h) & (z > 2 * h) & (z < fill - 2 * h)
    assert bulk.sum() > 100
    ratio = np.sum((acceleration * swirl)[bulk]) / np.sum((expected * swirl)[bulk])
    assert 0.8 < ratio < 1.05, ratio


def test_the_integrated_density_is_held_within_its_bounds(wcsph) -> None:
    """Particles packed far closer than a spacing (liquid pooled against the wall of a cup
    lying on its side, in_domain config 30 under a learned policy) once made the explicit
    density diffusion grow the density to 1e34 and the cup's force NaN. The integrated
    density is clamped to bounds no liquid state reaches: a particle pushed out of them comes
    back inside at the next substep, and the liquid stays finite."""
    lowest, highest = 0.5, 2.0  # rho / rho_0, fluid.layout_wcsph.DENSITY_BOUNDS
    radius, fill = CUPS[1]
    _settle(wcsph, radius, fill, seconds=0.3)
    state = wcsph.state_dict()
    active = np.flatnonzero(state["active"][0])
    assert lowest < state["density"][0][active].min()
    # At most twice the hydrostatic compression at the floor, far inside the bounds.
    assert state["density"][0][active].max() < (
        1.0 + 2.0 * validation.GRAVITY * fill / wcsph.config.sound_speed**2) < highest
    state["density"][0][active[:20]] = 50.0
    state["density"][0][active[20:40]] = -50.0
    wcsph.load_state_dict(state)
    pose = np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])
    wcsph.step(pose, 1.0e-4)  # one substep
    density = wcsph.state_dict()["density"][0][active]
    assert lowest <= density.min() and density.max() <= highest
    for _ in range(20):
        wcsph.step(pose, DT)
    after = wcsph.state_dict()
    assert np.all(np.isfinite(after["positions"][0][active]))
    assert np.all(np.isfinite(wcsph.cup_wrench()))
