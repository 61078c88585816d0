"""Physical validation of the PBF liquid (hydrostatics, steady tilt, sloshing, leaks)."""

from __future__ import annotations

import numpy as np
import pytest

import fluid
from fluid import validation
from fluid._sph import poly6

# Same constants as conftest.py (kept local: tests/ is not a package).
RADIUS, SPACING, DT = 0.035, 0.005, 0.01


def identity_pose(x: float = 0.0) -> np.ndarray:
    return np.array([[x, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])


OFFSET = 0.004  # cavity_offset of the cup_sim fixture


def _active(x: np.ndarray) -> np.ndarray:
    return x[~np.isnan(x[:, 0])]


def test_hydrostatic_rest(cup_sim: fluid.PBFFluid) -> None:
    cup_sim.reset(identity_pose())
    n = int(cup_sim.num_active()[0])
    # Expected free surface = liquid volume / cross-section.
    h_expected = n * SPACING**3 / (np.pi * RADIUS**2)
    heights = []
    for k in range(150):
        cup_sim.step(identity_pose(), DT)
        if k >= 50 and k % 10 == 0:
            x = _active(cup_sim.positions()[0])
            # For a uniform column the mean particle height is half the column height.
            heights.append(2.0 * (x[:, 2].mean() - OFFSET))
    x = _active(cup_sim.positions()[0])
    v = _active(cup_sim.velocities()[0])
    # Surface height within 6 %: Jacobi PBF with 3 iterations leaves ~1-4 % hydrostatic
    # compression plus the density deficit at wall corners (only the nearest wall is modelled).
    assert abs(heights[-1] - h_expected) < 0.06 * h_expected, (heights[-1], h_expected)
    # No drift: the height changes by less than a quarter spacing over the last 1 s.
    assert np.ptp(heights) < 0.25 * SPACING, heights
    # At rest: the bulk does not move (centre-of-mass speed < 5 mm/s).  Individual particle
    # speeds carry PBF pressure noise of order g * dt_substep (~3 cm/s): each substep gravity
    # adds g*dt and 3 Jacobi iterations remove it only approximately, so the per-particle
    # bound is 2 g dt.
    assert np.linalg.norm(v.mean(axis=0)) < 0.005, v.mean(axis=0)
    assert np.linalg.norm(v, axis=1).mean() < 2 * 9.81 * DT / 3
    # Density error in the interior (away from walls and free surface) within 3 %.
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=2)
    rho = poly6(d, cup_sim.h).sum(axis=1) / cup_sim._s0
    r = np.hypot(x[:, 0], x[:, 1])
    z = x[:, 2] - OFFSET
    inner = (r < RADIUS - cup_sim.h) & (z > cup_sim.h) & (z < h_expected - 1.5 * cup_sim.h)
    assert inner.sum() > 50
    assert abs(rho[inner].mean() - 1.0) < 0.03, rho[inner].mean()
    # Static full cup: the liquid presses on the cup with its weight, -m g z (3 %: residual
    # vertical jitter of the settling particles), and no torque about the axis origin.
    w = cup_sim.cup_wrench()[0]
    mg = cup_sim.liquid_mass()[0] * 9.81
    assert abs(w[2] + mg) < 0.03 * mg, (w, mg)
    assert np.all(np.abs(w[:2]) < 0.03 * mg)
    assert cup_sim.spilled_fraction()[0] == 0.0


def test_free_surface_tilt_under_acceleration(cup_sim: fluid.PBFFluid, settled_state) -> None:
    cup_sim.load_state_dict(settled_state)
    a, t_ramp = 2.5, 0.3  # m/s^2; ramp the acceleration slower than the slosh period

    def xc(t: float) -> float:
        if t < t_ramp:
            return a * t**3 / (6 * t_ramp)
        return a * t_ramp**2 / 6 + a * t_ramp / 2 * (t - t_ramp) + 0.5 * a * (t - t_ramp) ** 2

    slopes, fx = [], []
    for k in range(90):
        t = (k + 1) * DT
        pose = identity_pose(x=xc(t))
        cup_sim.step(pose, DT)
        if t > 0.9 - 0.3:  # average over ~1 slosh period once the acceleration is steady
            slopes.append(validation.surface_slope(cup_sim, RADIUS, pose[0, 0]))
            fx.append(cup_sim.cup_wrench()[0, 0])
    angle = np.degrees(np.arctan(-np.mean(slopes)))
    expected = np.degrees(np.arctan(a / 9.81))
    # 20 %: residual sloshing from the ramp, 7 particles across the radius, compressibility.
    assert abs(angle - expected) < 0.2 * expected, (angle, expected)
    # The liquid pushes back on the cup with -m a along x (15 %, same reasons).
    m = cup_sim.liquid_mass()[0]
    assert abs(np.mean(fx) + m * a) < 0.15 * m * a, (np.mean(fx), -m * a)
    assert cup_sim.spilled_fraction()[0] == 0.0


def test_first_sloshing_mode_period(cup_sim: fluid.PBFFluid, settled_state) -> None:
    cup_sim.load_state_dict(settled_state)
    amp, t_move = 0.01, 0.1  # 1 cm lateral move (half cosine over 0.1 s), then hold
    com, ts = [], []
    for k in range(100):
        t = (k + 1) * DT
        xcup = amp * 0.5 * (1 - np.cos(np.pi * min(t / t_move, 1.0)))
        cup_sim.step(identity_pose(x=xcup), DT)
        x = _active(cup_sim.positions()[0])
        com.append(x[:, 0].mean() - xcup)
        ts.append(t)
    y, ts_a = np.array(com), np.array(ts)
    ext = [ts_a[i] for i in range(1, len(y) - 1)
           if (y[i] - y[i - 1]) * (y[i + 1] - y[i]) < 0 and ts_a[i] > t_move]
    period = 2.0 * float(np.mean(np.diff(ext[:4])))  # from the first three half-periods
    k = 1.8412 / RADIUS
    n = settled_state["active"].sum()
    depth = n * SPACING**3 / (np.pi * RADIUS**2)
    theory = 2 * np.pi / np.sqrt(9.81 * k * np.tanh(k * depth))
    # 12 %: the mode is resolved by ~14 particles across the diameter, PBF is slightly
    # compressible and strongly damps the mode (only ~3 clean extrema are available).
    assert abs(period - theory) < 0.12 * theory, (period, theory, ext)


def test_no_leak_hard_shake(cup_sim: fluid.PBFFluid) -> None:
    def run() -> tuple[np.ndarray, np.ndarray]:
        cup_sim.reset(identity_pose(), fill_height=0.03)
        n0 = cup_sim.num_active()[0]
        worst = -1.0
        for k in range(60):
            t = (k + 1) * DT
            # Smoothly enveloped (0.2 s) shake: 2 cm at 2 Hz (3 m/s^2) plus +-0.25 rad at 1.5 Hz
            # about y, below the 3.5 Hz slosh resonance of the 3 cm fill so waves stay < rim.
            env = 0.5 * (1 - np.cos(np.pi * min(t / 0.2, 1.0)))
            ang = env * 0.25 * np.sin(2 * np.pi * 1.5 * t)
            q = fluid.axis_angle_quat([0, 1, 0], ang)
            pose = np.concatenate([[env * 0.02 * np.sin(2 * np.pi * 2 * t), 0.0, 0.0], q])[None]
            cup_sim.step(pose, DT)
            x = cup_sim.positions()[0]
            assert not np.isnan(x[:n0]).any()
            rot = fluid.quat_to_matrix(q)
            local = (x[:n0] - pose[0, :3]) @ rot
            local[:, 2] -= OFFSET
            # Signed distance outside the (open-top) cavity: > 0 would mean through a wall.
            worst = max(worst, float(cup_sim.cavities[0].sdf(local, open_top=True).max()))
        assert cup_sim.num_active()[0] == n0
        return cup_sim.positions(), np.array(worst)

    pos1, worst = run()
    # Every particle centre stays inside the cavity (tolerance 0: the projection keeps half a
    # spacing from the walls; a tiny float slack of 1e-4 m is allowed).
    assert worst < 1e-4, worst
    assert cup_sim.spilled_fraction()[0] == 0.0
    # Determinism on CPU: serial counting sort => identical neighbour order => identical sums.
    pos2, _ = run()
    np.testing.assert_array_equal(pos1, pos2)


def test_no_collapse_or_splash_after_reset(cup_sim: fluid.PBFFluid) -> None:
    """Right after reset the column already stands at volume / cross-section: it settles by
    the solver's hydrostatic compression only (a few %), with no splash towards the rim."""
    cup_sim.reset(identity_pose())
    n = int(cup_sim.num_active()[0])
    h_expected = n * SPACING**3 / (np.pi * RADIUS**2)
    x = _active(cup_sim.positions()[0])
    assert abs(2.0 * (x[:, 2].mean() - OFFSET) - h_expected) < 0.02 * h_expected
    top = []
    for _ in range(30):
        cup_sim.step(identity_pose(), DT)
        top.append(_active(cup_sim.positions()[0])[:, 2].max() - OFFSET)
    # The old seeding stood 18% too tall and fell by a centimetre; its splash rose above it.
    assert max(top) < h_expected + SPACING, (max(top), h_expected)
    x = _active(cup_sim.positions()[0])
    assert 2.0 * (x[:, 2].mean() - OFFSET) > 0.94 * h_expected


def _swirl(state: dict, omega: float) -> dict:
    """The settled state with the liquid in rigid rotation omega (rad/s) about the cup axis."""
    state = {k: np.array(v) for k, v in state.items()}
    x = state["positions"][0]
    v = np.zeros_like(x)
    v[:, 0], v[:, 1] = -omega * x[:, 1], omega * x[:, 0]
    state["velocities"] = np.nan_to_num(v)[None].astype(np.float32)
    return state


def _angular_momentum(sim: fluid.PBFFluid) -> float:
    x, v = sim.positions()[0], sim.velocities()[0]
    m = ~np.isnan(x[:, 0])
    return float(np.mean(x[m, 0] * v[m, 1] - x[m, 1] * v[m, 0]))


def test_vorticity_confinement_is_off_by_default_and_feeds_rotation(cup_sim, settled_state):
    with pytest.raises(ValueError, match="vorticity_epsilon"):
        fluid.PBFFluid(fluid.CupCavity.cylinder(RADIUS, 0.10), vorticity_epsilon=-1.0)
    assert cup_sim.vorticity == 0.0
    omega = 6.0
    start = _swirl(settled_state, omega)
    l0 = float(np.nanmean(start["positions"][0, :, 0] ** 2 + start["positions"][0, :, 1] ** 2)
               * omega)
    sims = {"off": cup_sim}
    for loops in ("half", "full"):  # both loop layouts compute the curl and the confinement
        sims[f"on, {loops}"] = fluid.PBFFluid(
            fluid.CupCavity.cylinder(RADIUS, 0.10, wall_thickness=0.003), num_envs=1,
            fill_height=0.05, particle_spacing=SPACING, cavity_offset=OFFSET,
            vorticity_epsilon=0.05, pair_loops=loops)
    final = {}
    for name, sim in sims.items():
        sim.load_state_dict(start)
        sim.step(identity_pose(), DT)
        if name != "off":
            # The SPH curl of a rigid rotation is 2 omega along the axis (interior particles;
            # at walls and the free surface the neighbourhood is cut and the estimate drops).
            x = sim.positions()[0]
            w = sim.omega.to_numpy()[: len(x)]
            r = np.hypot(x[:, 0], x[:, 1])
            inner = (r < RADIUS - sim.h) & (x[:, 2] - OFFSET > sim.h) & (x[:, 2] - OFFSET < 0.03)
            assert inner.sum() > 30
            assert np.median(w[inner, 2]) == pytest.approx(2 * omega, rel=0.15)
            assert np.median(np.abs(w[inner, :2])) < 0.1 * 2 * omega
        for _ in range(39):
            sim.step(identity_pose(), DT)
        assert sim.spilled_fraction()[0] == 0.0
        assert not np.isnan(sim.velocities()[0][~np.isnan(sim.positions()[0][:, 0])]).any()
        final[name] = _angular_momentum(sim)
    # Without it, XSPH and the solver slowly damp the swirl; with it, rotation is fed back
    # (strongly at this epsilon: the reason it is off by default).
    assert final["off"] < l0
    assert final["on, half"] > l0
    assert final["on, full"] == pytest.approx(final["on, half"], rel=0.05)
