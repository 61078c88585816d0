"""API behaviour: validation, state round trip, batching independence, SDF, spill detection."""

from __future__ import annotations

import numpy as np
import pytest

import fluid

RADIUS, SPACING, DT = 0.035, 0.005, 0.01


def pose(x: float = 0.0, n: int = 1) -> np.ndarray:
    return np.repeat(np.array([[x, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]]), n, axis=0)


def test_invalid_arguments(cup_sim: fluid.PBFFluid) -> None:
    cav = fluid.CupCavity.cylinder(RADIUS, 0.10)
    with pytest.raises(ValueError, match="fill_height"):
        fluid.PBFFluid(cav, fill_height=0.2, particle_spacing=SPACING)
    with pytest.raises(ValueError, match="too coarse"):
        fluid.PBFFluid(cav, fill_height=0.05, particle_spacing=0.02)
    with pytest.raises(ValueError, match="device"):
        fluid.PBFFluid(cav, fill_height=0.05, particle_spacing=SPACING, device="tpu")
    with pytest.raises(ValueError, match="strictly increasing"):
        fluid.CupCavity.from_profile([0.03, 0.03], [0.0, 0.0])
    with pytest.raises(ValueError):
        fluid.CupCavity.cylinder(-1.0, 0.1)
    with pytest.raises(ValueError, match="kinematic viscosity >= 0"):
        fluid.Liquid(cav, fill_height=0.05, particle_spacing=SPACING, scheme="wcsph",
                     viscosity=-1e-6)
    with pytest.raises(ValueError, match="with \"pbf\" the valid value is water's 1e-06"):
        fluid.PBFFluid(cav, fill_height=0.05, particle_spacing=SPACING, viscosity=1e-3)
    cup_sim.reset(pose())
    bad = pose()
    bad[0, 2] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        cup_sim.step(bad, DT)
    with pytest.raises(ValueError, match="NaN"):
        cup_sim.reset(bad)
    with pytest.raises(ValueError, match="shape"):
        cup_sim.step(np.zeros((2, 7)), DT)
    with pytest.raises(ValueError, match="shape"):
        cup_sim.step(np.zeros((1, 6)), DT)
    with pytest.raises(ValueError, match="fill_height"):
        cup_sim.reset(pose(), fill_height=0.2)
    with pytest.raises(ValueError, match="boxes"):
        cup_sim.set_obstacles(np.zeros((1, 2, 5)))
    with pytest.raises(ValueError, match="dt"):
        cup_sim.step(pose(), -0.01)


def test_torch_poses_accepted(cup_sim: fluid.PBFFluid) -> None:
    torch = pytest.importorskip("torch")
    cup_sim.reset(torch.tensor(pose(), dtype=torch.float32))
    cup_sim.step(torch.tensor(pose(0.001)), DT)
    assert np.isfinite(cup_sim.positions()[0][: cup_sim.num_active()[0]]).all()


def test_state_dict_round_trip(cup_sim: fluid.PBFFluid, settled_state) -> None:
    cup_sim.load_state_dict(settled_state)
    for k in range(5):
        cup_sim.step(pose(0.003 * (k + 1)), DT)
    sd = cup_sim.state_dict()
    assert all(v.dtype in (np.float32, np.bool_, np.int32) for v in sd.values())
    for k in range(3):
        cup_sim.step(pose(0.015 + 0.004 * k), DT)
    ref_pos, ref_w = cup_sim.positions(), cup_sim.cup_wrench()
    cup_sim.load_state_dict(sd)
    for k in range(3):
        cup_sim.step(pose(0.015 + 0.004 * k), DT)
    # Exact: same inputs, same state, deterministic CPU kernels.
    np.testing.assert_array_equal(cup_sim.positions(), ref_pos)
    np.testing.assert_array_equal(cup_sim.cup_wrench(), ref_w)


def test_batched_envs_independent(two_cup_sim: fluid.PBFFluid) -> None:
    sim = two_cup_sim

    def run(shake_env1: bool) -> np.ndarray:
        sim.reset(pose(n=2))
        for k in range(20):
            p = pose(n=2)
            if shake_env1:
                p[1, 0] = 0.01 * np.sin(2 * np.pi * 2 * (k + 1) * DT)
            sim.step(p, DT)
            substeps.append(sim.last_num_substeps)
        return sim.positions()

    substeps: list[int] = []

    a = run(False)
    b = run(True)
    assert sim.num_active()[0] != sim.num_active()[1]  # different cavities, different counts
    assert len(set(substeps)) == 1  # same substep schedule in both runs (see comment below)
    # Env 0 is bit-identical.  (The substep count is shared by all envs; here the dt cap sets
    # it in both runs.  A fast env raises the count for all envs, which changes the others'
    # results only by time discretisation.)
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.allclose(np.nan_to_num(a[1]), np.nan_to_num(b[1]))
    # The tapered cup's liquid stays inside its exact (numpy) SDF.
    n1 = sim.num_active()[1]
    local = b[1][:n1] - np.array([0.02 * np.sin(2 * np.pi * 2 * 20 * DT) * 0.5, 0.0, 0.0])
    assert sim.cavities[1].sdf(local, open_top=True).max() < 1e-4


def test_profile_sdf_hand_computed() -> None:
    cav = fluid.CupCavity.from_profile([0.03, 0.04], [0.0, 0.08], wall_thickness=0.003)
    wall_len = np.hypot(0.01, 0.08)
    pts = np.array([
        [0.0, 0.0, 0.04],   # on axis: nearest is the sloped wall
        [0.05, 0.0, 0.04],  # outside radially (projection lands inside the wall segment)
        [0.01, 0.0, -0.02],  # below the floor
        [0.0, 0.0, 0.10],   # above the rim on the axis
    ])
    expected = np.array([
        -(0.01 * 0.04 + 0.08 * 0.03) / wall_len,  # |cross(b - a, q - a)| / |b - a|
        abs(0.01 * 0.04 - 0.08 * 0.02) / wall_len,
        0.02,
        0.02,  # closed top: distance to the rim disk
    ])
    np.testing.assert_allclose(cav.sdf(pts), expected, atol=1e-12)
    # Open top: above the rim inside the rim radius counts as inside; nearest is the lip.
    np.testing.assert_allclose(cav.sdf(pts[3:], open_top=True), [-np.hypot(0.04, 0.02)],
                               atol=1e-12)
    # Inside the 3 mm wall at mid height: negative, ~ the horizontal 1.5 mm times cos(slope).
    d = cav.solid_sdf(np.array([[0.0365, 0.0, 0.04]]), base_thickness=0.003)
    np.testing.assert_allclose(d, [-0.0015 * 0.08 / wall_len], atol=1e-9)
    assert cav.solid_sdf(np.array([[0.01, 0.0, -0.0015]]), 0.003)[0] < 0  # inside the base
    assert cav.solid_sdf(np.array([[0.01, 0.0, 0.01]]), 0.003)[0] > 0  # in the cavity
    np.testing.assert_allclose(cav.volume_below(0.08),
                               np.pi * 0.08 * (0.03**2 + 0.03 * 0.04 + 0.04**2) / 3)


def test_spill_when_tipped_and_not_when_gentle(cup_sim: fluid.PBFFluid, settled_state) -> None:
    cup_sim.load_state_dict(settled_state)
    cup_sim.set_obstacles(np.zeros((1, 0, 6)), floor_height=-0.2)
    # Gentle: 10 cm in 1 s with a smooth (cosine) velocity profile.
    for k in range(100):
        t = (k + 1) * DT
        cup_sim.step(pose(0.05 * (1 - np.cos(np.pi * t))), DT)
    assert cup_sim.spilled_fraction()[0] == 0.0
    m0 = cup_sim.liquid_mass()[0]
    assert m0 == pytest.approx(cup_sim.num_active()[0] * 1000.0 * SPACING**3)
    # Tip over: rotate 150 deg about x in 0.5 s (~5 rad/s), then hold upside-down-ish.
    for k in range(90):
        t = min((k + 1) * DT / 0.5, 1.0)
        q = fluid.axis_angle_quat([1, 0, 0], np.radians(150) * t)
        cup_sim.step(np.concatenate([[0.1, 0.0, 0.0], q])[None], DT)
    frac = cup_sim.spilled_fraction()[0]
    # Most of the liquid must have left (> 60 %); liquid mass drops accordingly.
    assert frac > 0.6, frac
    assert cup_sim.liquid_mass()[0] < 0.4 * m0
    x = cup_sim.positions()[0]
    assert np.nanmin(x[:, 2]) >= -0.2 - 1e-4  # spilled liquid rests on the floor plane
    cup_sim.set_obstacles(np.zeros((1, 0, 6)), floor_height=-1e3)


def test_seeding_fills_each_layer_up_to_the_wall() -> None:
    """Seeded columns stand at volume / cross-section, so the liquid does not collapse after
    reset. The old square-lattice seeding left a ring by a round wall unfilled and stood
    12-18% too tall in these cups."""
    s = 0.005
    cups = [fluid.CupCavity.cylinder(0.035, 0.10), fluid.CupCavity.cylinder(0.045, 0.13),
            fluid.CupCavity.from_profile([0.028, 0.038], [0.0, 0.12])]  # a tapered glass
    for cavity in cups:
        fill = 0.06
        points = cavity.lattice_fill(fill, s)
        assert len(points) == round(cavity.volume_below(fill) / s**3)
        assert np.all(cavity.sdf(points, open_top=True) <= -0.5 * s + 0.02 * s)
        # Layers one spacing apart, particles about one spacing apart within each layer.
        tree_d = np.linalg.norm(points[:, None] - points[None], axis=2)
        np.fill_diagonal(tree_d, np.inf)
        assert tree_d.min() > 0.7 * s
        # Particles per full layer = layer area / s^2, the wall ring included: the seeded
        # column height (volume-weighted) is the fill height.
        z = points[:, 2]
        full = z < z.max() - s
        layers = np.unique(np.round(z[full] / s - 0.5))
        for k in layers[::4]:
            zk = (k + 0.5) * s
            area = np.pi * float(cavity.radius_at(zk)) ** 2
            count = np.sum(np.abs(z - zk) < 0.25 * s)
            assert abs(count * s * s - area) < 0.04 * area, (k, count * s * s, area)
        assert z.max() < fill + s  # at most a partial layer above


def test_half_pair_loops_match_full_pair_loops(cup_sim: fluid.PBFFluid, settled_state) -> None:
    """The CPU default ("half": each pair once, partial sums scattered forward) and the GPU
    way ("full": every particle sums all its neighbours) are the same solver; only the float
    summation order differs."""
    assert cup_sim.pair_loops == "half"  # the CPU default
    with pytest.raises(ValueError, match="pair_loops"):
        fluid.PBFFluid(cup_sim.cavities[0], particle_spacing=SPACING, pair_loops="quarter")
    _assert_layouts_agree(cup_sim, _like(cup_sim, pair_loops="full"), settled_state)


def test_start_gradients_are_the_same_solver_in_both_layouts(cup_sim: fluid.PBFFluid,
                                                             settled_state) -> None:
    """``constraint_gradients="start"`` (SHAKE's directions, from x^n) computes the same
    physics in both pair layouts, and it is not the default projection: after the same shake
    it leaves the particles elsewhere."""
    half = _like(cup_sim, constraint_gradients="start")
    _assert_layouts_agree(half, _like(cup_sim, pair_loops="full", constraint_gradients="start"),
                          settled_state)
    cup_sim.load_state_dict(settled_state)
    for k in range(3):
        cup_sim.step(pose(0.004 * (k + 1)), DT)
    gap = np.linalg.norm(cup_sim.positions()[0] - half.positions()[0], axis=1)
    assert np.nanmedian(gap) > 1e-5


def test_shepard_lambdas_are_the_same_solver_in_both_layouts(cup_sim: fluid.PBFFluid,
                                                             settled_state) -> None:
    """``lambda_smoothing="shepard"`` (lambdas averaged over the kernel before the position
    pass) computes the same physics in both pair layouts, frozen neighbours included, and
    it is not the default projection."""
    half = _like(cup_sim, lambda_smoothing="shepard", scorr_k=0.0)
    _assert_layouts_agree(half, _like(cup_sim, pair_loops="full", lambda_smoothing="shepard",
                                      scorr_k=0.0), settled_state)
    plain = _like(cup_sim, scorr_k=0.0)
    plain.load_state_dict(settled_state)
    half.load_state_dict(settled_state)
    for k in range(3):
        for sim in (plain, half):
            sim.step(pose(0.004 * (k + 1)), DT)
    gap = np.linalg.norm(plain.positions()[0] - half.positions()[0], axis=1)
    assert np.nanmedian(gap) > 1e-5


def test_wcsph_half_pair_loops_match_full_pair_loops(cup_sim: fluid.PBFFluid) -> None:
    """WCSPH's passes on the half lists (CPU) and its loops on the full lists (CUDA's
    layout) are the same solver, the integrated density and its "cup_mean" resync included:
    positions, wrench and densities agree to float rounding through a shake."""
    half = fluid.Liquid(cup_sim.cavities[0], fill_height=float(cup_sim.fill_height[0]),
                        particle_spacing=SPACING, cavity_offset=cup_sim.cavity_offset,
                        scheme="wcsph")
    full = fluid.Liquid(cup_sim.cavities[0], fill_height=float(cup_sim.fill_height[0]),
                        particle_spacing=SPACING, cavity_offset=cup_sim.cavity_offset,
                        scheme="wcsph", pair_loops="full")
    assert half.config.effective_density_resync == "cup_mean"
    half.reset(pose())
    for _ in range(40):
        half.step(pose(), DT)
    _assert_layouts_agree(half, full, half.state_dict())
    np.testing.assert_allclose(half.state_dict()["density"], full.state_dict()["density"],
                               rtol=0, atol=1e-4)


def _like(sim: fluid.PBFFluid, **options) -> fluid.PBFFluid:
    """A solver for ``sim``'s cup and fill with other config fields."""
    return fluid.PBFFluid(sim.cavities[0], fill_height=float(sim.fill_height[0]),
                          particle_spacing=SPACING, cavity_offset=sim.cavity_offset, **options)


def _assert_layouts_agree(half: fluid.LiquidSolver, full: fluid.LiquidSolver,
                          settled_state) -> None:
    """Both solvers stepped from ``settled_state`` through a shake agree to float rounding.
    Some particles are frozen in the middle of the liquid, so rows that only scatter and
    lists that hold frozen particles before and after a row are both exercised."""
    assert (half.pair_loops, full.pair_loops) == ("half", "full")
    state = {k: v.copy() for k, v in settled_state.items()}
    z = state["positions"][0, :, 2]
    band = state["active"][0] & (np.abs(z - np.nanmedian(z[state["active"][0]])) < 0.004)
    band &= np.arange(len(z)) % 3 == 0
    assert band.sum() > 20
    state["spilled"][0, band] = True
    state["frozen"][0, band] = True
    for sim in (half, full):
        sim.load_state_dict(state)
    for k in range(3):  # a shake: every particle moves, lists are rebuilt
        for sim in (half, full):
            sim.step(pose(0.004 * (k + 1)), DT)
        half_pos, full_pos = half.positions(), full.positions()
        frozen = half.particle_states()[0] == 3
        np.testing.assert_array_equal(frozen, full.particle_states()[0] == 3)
        np.testing.assert_array_equal(half_pos[0, frozen], state["positions"][0, frozen])
        # Float rounding grows ~10x per step in a sloshing liquid (chaotic); a missed or
        # doubled pair moves particles by > 1e-4 m in one substep.
        np.testing.assert_allclose(half_pos, full_pos, rtol=0, atol=2e-6 * 10**k)
        np.testing.assert_allclose(half.cup_wrench(), full.cup_wrench(), rtol=1e-3,
                                   atol=1e-4)
    moved = np.linalg.norm(half_pos[0] - settled_state["positions"][0], axis=1)
    assert np.nanmedian(moved[~frozen]) > 0.004  # the test really moved the liquid


def test_liquid_sleeps_in_a_still_cup_and_wakes_when_it_moves(
        cup_sim: fluid.PBFFluid, settled_state) -> None:
    """With ``sleep_after`` the solver holds a settled liquid once the cup has stood still that
    long, and integrates again as soon as the cup moves (a slow creep included)."""
    cup_sim.load_state_dict(settled_state)
    try:
        cup_sim.sleep_after = 0.05
        for _ in range(5):  # 0.05 s of stillness: still integrating
            cup_sim.step(pose(), DT)
            assert cup_sim.last_num_substeps > 0
        cup_sim.step(pose(), DT)
        assert cup_sim.last_num_substeps == 0
        held = cup_sim.positions().copy()
        for _ in range(10):
            cup_sim.step(pose(), DT)
        np.testing.assert_array_equal(cup_sim.positions(), held)
        # The sleep survives a state round trip (replays reproduce it).
        cup_sim.load_state_dict(cup_sim.state_dict())
        cup_sim.step(pose(), DT)
        assert cup_sim.last_num_substeps == 0
        # 0.05 mm per step is below the stillness threshold per step, not in total.
        creep = [pose(5e-5 * k) for k in range(1, 4)]
        substeps = []
        for crept in creep:
            cup_sim.step(crept, DT)
            substeps.append(cup_sim.last_num_substeps)
        assert substeps[0] == 0 and substeps[-1] > 0
        assert np.abs(cup_sim.positions() - held).max() > 0
    finally:
        cup_sim.sleep_after = None
    with pytest.raises(ValueError, match="sleep_after"):
        fluid.PBFFluid(fluid.CupCavity.cylinder(radius=0.03, height=0.08), sleep_after=-1.0)


def test_shared_pair_terms_match_the_numpy_kernels(cup_sim: fluid.PBFFluid) -> None:
    """The pair terms that both layouts share (``fluid/constraints.py``) are the normalised
    poly6 weight (eq. 2), spiky gradient (eq. 8) and s_corr (eq. 13) of ``fluid._sph``."""
    import taichi as ti

    from fluid._sph import poly6, spiky_grad_mag

    terms, h = cup_sim.constraints, cup_sim.h
    rng = np.random.default_rng(0)
    d = rng.normal(size=(200, 3))
    d *= (rng.uniform(0.05, 1.2, size=200) * h / np.linalg.norm(d, axis=1))[:, None]
    offsets = ti.Vector.field(3, ti.f32, len(d))
    results = ti.field(ti.f32, (len(d), 5))
    offsets.from_numpy(d.astype(np.float32))

    @ti.kernel
    def evaluate():  # no annotated arguments: this module's annotations are strings
        for k in range(offsets.shape[0]):
            w, g, scorr = terms.pair_terms(offsets[k])
            results[k, 0] = w
            for a in ti.static(range(3)):
                results[k, 1 + a] = g[a]
            results[k, 4] = scorr

    evaluate()
    out = results.to_numpy()
    r = np.linalg.norm(d, axis=1)
    s0, g0 = cup_sim._s0, cup_sim._g0
    w = poly6(r, h) / s0
    grad = -(spiky_grad_mag(r, h) / s0 / r)[:, None] * d
    w_dq = poly6(np.array([0.2 * h]), h)[0] / s0
    scorr = np.where(r < h, -0.1 / g0 * (w / w_dq) ** 4, 0.0)
    assert (r > h).any() and (r < h).any()
    np.testing.assert_allclose(out[:, 0], w, rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(out[:, 1:4], grad, rtol=1e-4, atol=1e-3 * np.abs(grad).max())
    np.testing.assert_allclose(out[:, 4], scorr, rtol=1e-4, atol=1e-6 * np.abs(scorr).max())


def test_liquid_builds_the_named_and_the_default_scheme(cup_sim: fluid.PBFFluid,
                                                        settled_state) -> None:
    """``fluid.Liquid`` with the constructor's arguments and no scheme builds the default
    scheme's solver with its default config; with ``scheme="pbf"`` it is ``PBFFluid`` with the
    same config, and steps bit for bit as that class built directly."""
    default = fluid.Liquid(cup_sim.cavities[0], fill_height=float(cup_sim.fill_height[0]),
                           particle_spacing=SPACING, cavity_offset=cup_sim.cavity_offset)
    assert type(default) is fluid.solver_class(fluid.DEFAULT_SCHEME)
    assert default.config == fluid.config_class(fluid.DEFAULT_SCHEME)()
    twin = fluid.Liquid(cup_sim.cavities[0], fill_height=float(cup_sim.fill_height[0]),
                        particle_spacing=SPACING, cavity_offset=cup_sim.cavity_offset,
                        scheme="pbf")
    assert type(twin) is fluid.PBFFluid
    assert twin.config == cup_sim.config == fluid.PBFConfig()
    for sim in (cup_sim, twin):
        sim.load_state_dict(settled_state)
    for k in range(3):
        for sim in (cup_sim, twin):
            sim.step(pose(0.004 * (k + 1)), DT)
        np.testing.assert_array_equal(twin.positions(), cup_sim.positions())
        np.testing.assert_array_equal(twin.cup_wrench(), cup_sim.cup_wrench())
