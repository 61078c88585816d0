"""``scheme="wcsph"``: weakly compressible SPH with symplectic Euler; its terms and the half pair
lists' passes (the full lists' are in ``layout_wcsph_full.py``).

PBF projects positions onto the density constraint; each projection is an inelastic collision
at the particle scale, and a coarse liquid loses its slosh energy into that jitter
(``docs/liquid.md``).  Here the pressure is a force instead: Monaghan's WCSPH (1994, 2005)
with a linear equation of state p / rho_0 = c^2 max(rho / rho_0 - 1, 0), the symmetric
pressure gradient, Monaghan's artificial viscosity alpha, and symplectic Euler
(v += dt a(x, v); x += dt v), which keeps the energy of an undamped oscillation bounded.

A substep: neighbour lists at x (``substep.py``, with a prediction that does not move the
particle), then passes over the pair lists, each completing a row (particle) before the next:
with "summation" a density pass (rho_i and the pressure term q_i = p_i / (rho_0 rho~_i^2));
a force pass (pressure, viscosity, the wall's virtual particles at the wall density Psi~ and
gravity) that advances the velocity and position, projects onto the boundary as a safety net
and does the shared velocity bookkeeping (impulse on the cup, spill and freeze); with
"continuity" a density-rate pass; then XSPH or the commit of the new positions.  Kernels are
the PBF solver's normalised ones (``constraints.py``), so m_j grad W_ij / rho_0 is grad W~_ij.

The density comes in two ways (``density_mode``).  "summation": rho~_i = sum_j W~_ij + Psi~,
evaluated in the density pass.  "continuity" (the default): rho~_i is a state variable; the
prediction takes q from it (into ``lam``, once per particle), the force pass caches each
pair's grad W~_ij at x^n, and the rate pass then
integrates delta-SPH's continuity equation with the new velocities, while the wall's part
Psi~(d_i) is updated from the wall distance at each substep's start.  With ``density_resync``
"cup_mean" the force pass also sums the pairs' W~_ij at x^n, so the rise of that sum since the
last force pass is known: its error against the rate pass's first-order rise, averaged over
each cup's particles, is added to their densities at the next substep's start.
"""

# No ``from __future__ import annotations``: Taichi reads kernel and function annotations.
from typing import Any

import numpy as np
import taichi as ti
from numpy.typing import NDArray

from .layout_half import HalfPairLoops
from .params import GRAVITY
from .particles import IN_CUP, SPILLED

# Range of the integrated density rho / rho_0 (``density_rate_row``).
DENSITY_BOUNDS = (0.5, 2.0)


@ti.data_oriented
class WcsphTerms:
    """WCSPH's per-particle terms and fields, shared by both pair layouts (a mixin before
    ``HalfPairLoops`` or ``FullPairLoops``)."""

    def allocate(self) -> None:
        super().allocate()
        # a_cup - g per env (m/s^2, world): the pressure gradient per unit density of liquid
        # moving with its cup, the reference the density diffusion leaves alone.
        self.specific_force = ti.Vector.field(3, ti.f32, self.prm.num_envs)
        # "cup_mean" resync: each particle's pairs' kernel sum sum_j W~_ij at the last force
        # pass (-1: not yet taken), the rise the rate pass predicted for it since, and the
        # diffusion's rate (from the force pass to the rate pass); per env the error summed
        # over its in-cup particles, their count, and the mean error the coming substep adds.
        n = self.prm.num_particles if self.resyncs_density else 1
        self.pair_sum = ti.field(ti.f32, n)
        self.predicted_rise = ti.field(ti.f32, n)
        self.diffusion_rate = ti.field(ti.f32, self.prm.num_particles
                                       if self.integrates_density else 1)
        self.resync_error = ti.field(ti.f32, self.prm.num_envs)
        self.resync_count = ti.field(ti.i32, self.prm.num_envs)
        self.resync_shift = ti.field(ti.f32, self.prm.num_envs)

    def set_cup_acceleration(self, acceleration: NDArray[np.float64]) -> None:
        """The cups' accelerations (num_envs, 3) in m/s^2 over the coming step."""
        force = np.asarray(acceleration, np.float32).reshape(self.prm.num_envs, 3).copy()
        force[:, 2] += GRAVITY
        self.specific_force.from_numpy(force)


    @ti.func
    def predicted_position(self, i: ti.i32, st: ti.i32, e: ti.i32, s: ti.i32, dt: ti.f32):
        """Pairs are found at the current position x_i; records the free motion (gravity only)
        for the impulse bookkeeping and the wall distance at the substep's start pose."""
        pt = self.particles
        v = pt.vel[i]
        v[2] -= GRAVITY * dt
        pt.predicted_free[i] = pt.pos[i] + dt * v
        p, d, nw = self.geometry.project(pt.pos[i], pt.pos[i], st, e, s)
        if st == IN_CUP and self.geometry.to_local(p, e, s)[2] > self.geometry.rim_height[e]:
            # No wall above the rim: its nearest "wall" is the lip, and virtual particles
            # there would hold back liquid pouring over it.
            d = 1.0
        pt.wall_dist[i] = d
        pt.wall_normal[i] = nw
        if ti.static(self.prm.density_mode == "continuity"):
            # The wall's part of the density follows the wall distance (a moving cup
            # included); the fluid pairs' part is integrated (``density_rate_row``).
            psi = 0.0
            if st == IN_CUP and d < self.prm.h:
                psi = self.terms.wall_table(self.terms.wall_density_table, d)
            if pt.wall_psi[i] >= 0.0:
                pt.density[i] += psi - pt.wall_psi[i]
            pt.wall_psi[i] = psi
            if ti.static(self.resyncs_density):
                if st == IN_CUP:
                    pt.density[i] += self.resync_shift[e]
            # The density holds until the rate pass: its pressure term, once per particle.
            pt.lam[i] = self.pressure_term(pt.density[i], st)
        return p


    @ti.func
    def start_substep(self, s: ti.i32, dt: ti.f32):
        """What both layouts do first: the resync's shift, the prediction and the grid."""
        if ti.static(self.resyncs_density):
            self.take_resync_shift()
        self.predict_and_find_neighbours(s, dt, self.grid.inverse_cell_size())

    @ti.func
    def take_resync_shift(self):
        """Each cup's mean resync error over the last force pass becomes the shift that this
        substep's prediction adds to its in-cup particles' densities."""
        ti.loop_config(serialize=True)
        for e in range(self.prm.num_envs):
            shift = 0.0
            if self.resync_count[e] > 0:
                shift = self.resync_error[e] / ti.cast(self.resync_count[e], ti.f32)
            self.resync_shift[e] = shift
            self.resync_error[e] = 0.0
            self.resync_count[e] = 0


    @property
    def integrates_density(self) -> bool:
        return self.prm.density_mode == "continuity"


    @property
    def resyncs_density(self) -> bool:
        return self.integrates_density and self.prm.density_resync == "cup_mean"


    @property
    def pair_positions(self) -> Any:
        """The field the force pass takes the pairs' x^n from: with "summation" the one the
        density pass took its gradients at (the substep's boundary projection of x)."""
        return self.particles.pos if self.integrates_density else self.particles.predicted


    @property
    def smooths_velocity(self) -> bool:
        """XSPH or vorticity confinement: a pass over the new velocities before the commit."""
        return self.prm.xsph > 0 or self.prm.vorticity > 0


    @ti.func
    def pressure_term(self, rho: ti.f32, st: ti.i32) -> ti.f32:
        """q = p / (rho_0 rho~^2) = c^2 max(rho~ - 1, 0) / rho~^2 of a moving particle, else 0."""
        q = 0.0
        if st == IN_CUP or st == SPILLED:
            q = ti.static(self.prm.sound_speed ** 2) * ti.max(rho - 1.0, 0.0) / (rho * rho)
        return q


    @ti.func
    def pressure(self, i: ti.i32) -> ti.f32:
        """q_i = p_i / (rho_0 rho~_i^2) of a moving particle (else 0), as the prediction
        ("continuity") or the density pass ("summation") left it in ``lam``."""
        q = 0.0
        st = self.particles.state[i]
        if st == IN_CUP or st == SPILLED:
            q = self.particles.lam[i]
        return q

    @ti.func
    def pair_force(self, i: ti.i32, j: ti.i32, dx: ti.template(), r2: ti.f32, g: ti.template(),
                   vi: ti.template(), qi: ti.f32, specific_force: ti.template()):
        """Pair (i, j)'s share of a_i, -(q_i + q_j + Pi_ij) grad W~_ij plus the laminar
        viscosity's, and (with "continuity") of d rho~_i/dt, the diffusion; both flip sign
        for j.  dx = x_i - x_j, r2 = |dx|^2, g = grad_i W~_ij.  The full lists' force loop
        calls it; the half lists' force row spells the same terms out, which runs its serial
        loop about a fifth faster on CPU (``benchmarks/bench_fluid.py``)."""
        pt = self.particles
        inv_r2 = 1.0 / (r2 + ti.static(0.01 * self.prm.h2))
        dv = vi - pt.vel[j]
        vr = dv.dot(dx)
        pij = 0.0
        if vr < 0.0:  # approaching: Monaghan's viscosity (1992), mu_ij < 0
            pij = -ti.static(self.prm.artificial_viscosity * self.prm.sound_speed
                             * self.prm.h) * vr * inv_r2
        term = -(qi + self.pressure(j) + pij) * g
        if ti.static(self.prm.viscosity > 0):
            # Morris et al. (1997) with rho_j ~ rho_0: m_j grad W_ij / rho_0 is g.
            term += (ti.static(2.0 * self.prm.viscosity) * dx.dot(g) * inv_r2) * dv
        diff = 0.0
        if ti.static(self.integrates_density):
            diff = self.diffusion_term(i, j, dx, g, inv_r2, specific_force)
        return term, diff

    @ti.func
    def kernel_terms(self, dx: ti.template(), r2: ti.f32):
        """W~_ij and grad_i W~_ij of the pair at offset dx, r2 = |dx|^2: zero beyond h, the
        gradient zero at r = 0 (``pair_terms`` without PBF's s_corr)."""
        w = 0.0
        g = ti.Vector([0.0, 0.0, 0.0])
        if r2 < self.prm.h2:
            w = self.terms.poly6(r2)
            if r2 > 1e-14:
                inv_r = ti.rsqrt(r2)
                x = self.prm.h - r2 * inv_r
                g = (-self.prm.c_spiky * x * x * inv_r) * dx
        return w, g


    @ti.func
    def diffusion_term(self, i: ti.i32, j: ti.i32, dx: ti.template(), g: ti.template(),
                       inv_r2: ti.f32, specific_force: ti.template()) -> ti.f32:
        """Pair (i, j)'s delta-SPH density diffusion into rho~_i (``density_rate_row``):
        -2 delta h c (rho~_j - rho~_i - (rho~H_j - rho~H_i)) x_ij . grad W~_ij / |x_ij|^2,
        the hydrostatic reference where either particle is in the cup; ``inv_r2`` is
        1 / (|x_ij|^2 + 0.01 h^2) and ``specific_force`` the env's a_cup - g."""
        pt = self.particles
        reference = 0.0
        # A pair that has left the cup (a pouring stream) is not at rest in it.
        if pt.state[i] == IN_CUP or pt.state[j] == IN_CUP:
            reference = ti.static(1.0 / self.prm.sound_speed ** 2) * specific_force.dot(dx)
        jump = pt.density[j] - pt.density[i] - reference
        return (-ti.static(2.0 * self.prm.density_diffusion * self.prm.h * self.prm.sound_speed)
                * jump * dx.dot(g) * inv_r2)



@ti.data_oriented
class WcsphHalfLoops(WcsphTerms, HalfPairLoops):
    """WCSPH on the half layout's pair lists and partial sums (CPU, one serial launch)."""

    def allocate(self) -> None:
        super().allocate()
        # the pairs' kernel sum scattered to later rows ("cup_mean" resync)
        self.partial_sum = ti.field(ti.f32, self.prm.num_particles if self.resyncs_density
                                    else 1)

    @ti.func
    def substep_body(self, s: ti.i32, dt: ti.f32):
        self.start_substep(s, dt)
        self.pair_passes(s, dt)

    @ti.func
    def pair_passes(self, s: ti.i32, dt: ti.f32):
        self.build_pair_lists()
        if ti.static(not self.integrates_density):
            self.for_each_row(self.density_row, s, dt)
        self.for_each_row(self.force_row, s, dt)
        if ti.static(self.integrates_density):
            self.for_each_row(self.density_rate_row, s, dt)
        if ti.static(self.smooths_velocity):
            self.xsph_and_commit(s, dt)
        elif ti.static(not self.integrates_density):
            self.for_each_row(self.commit_row, s, dt)
        if ti.static(self.prm.vorticity > 0):
            self.for_each_row(self.vorticity_row, s, dt)

    @ti.func
    def commit_row(self, k: ti.i32, i: ti.i32, s: ti.i32, dt: ti.f32):
        """x_i = x*_i, v_i = the updated velocity, without a pair loop (no XSPH)."""
        pt = self.particles
        zero = ti.Vector([0.0, 0.0, 0.0])
        self.terms.commit_velocity(i, pt.state[i], pt.vel_raw[i], zero, zero, pt.predicted[i])

    @ti.func
    def density_row(self, k: ti.i32, i: ti.i32, s: ti.i32, dt: ti.f32):
        """rho~_i = sum_j W~_ij + Psi~(d_i) and q_i = p_i / (rho_0 rho~_i^2) into ``lam``."""
        pt = self.particles
        terms = self.terms
        pi = pt.predicted[i]
        rho = terms.poly6(0.0) + self.partial_rho[i]
        for p in range(self.pair_start[k], self.pair_start[k + 1]):
            j = self.pair_j[p]
            dx = pi - pt.predicted[j]
            w, g = self.kernel_terms(dx, dx.dot(dx))
            self.pair_grad[p] = g
            rho += w
            self.partial_rho[j] += w
        self.partial_rho[i] = 0.0
        st = pt.state[i]
        if st == IN_CUP and pt.wall_dist[i] < self.prm.h:
            rho += terms.wall_table(terms.wall_density_table, pt.wall_dist[i])
        pt.lam[i] = self.pressure_term(rho, st)

    @ti.func
    def density_rate_row(self, k: ti.i32, i: ti.i32, s: ti.i32, dt: ti.f32):
        """rho~_i += dt d rho~_i/dt, delta-SPH (Molteni & Colagrossi 2009, with the
        hydrostatic correction of Fourtakas et al. 2019):
        d rho~_i/dt = sum_j (v_i - v_j) . grad W~_ij
        + delta h c sum_j 2 (rho~_j - rho~_i - (rho~H_j - rho~H_i)) (x_j - x_i) . grad W~_ij
        / |x_ij|^2, with rho~H_j - rho~H_i = (a_cup - g) . (x_i - x_j) / c^2 where either
        particle is in the cup (0 between two spilled ones): the density of liquid at rest in
        its cup, which the diffusion would otherwise even out (with g alone, a cup accelerated
        sideways at 2 m/s^2 tilts the surface 2 deg past atan(a / g)). h is the kernel radius,
        twice the smoothing length of the delta-SPH papers, so their delta is twice ours.

        The diffusion depends on x^n and rho~^n only, so the force pass sums it
        (``diffusion_term``) and this pass adds the divergence term.  The velocities are the
        new ones, v^(n+1): with v^n, density and velocity would form a forward-Euler pair and
        every acoustic mode would grow.  A particle keeps the density it
        was given, so one at the free surface stays at rest density and the liquid below it
        keeps its hydrostatic head, where the kernel-deficient sum drops a kernel-deep layer
        to zero pressure (``docs/liquid.md``)."""
        pt = self.particles
        vi = pt.vel_raw[i]
        # The earlier rows' fluxes, and without the resync the force pass's diffusion too.
        rate = self.partial_rho[i]
        for p in range(self.pair_start[k], self.pair_start[k + 1]):
            j = self.pair_j[p]
            flux = (vi - pt.vel_raw[j]).dot(self.pair_grad[p])  # symmetric in i, j
            rate += flux
            self.partial_rho[j] += flux
        self.partial_rho[i] = 0.0
        if ti.static(self.resyncs_density):
            self.predicted_rise[i] = dt * rate
            rate += self.diffusion_rate[i]
        # Row i's rate is complete and no later row reads particle i: update it in place.
        st = pt.state[i]
        if st == IN_CUP or st == SPILLED:
            # The explicit diffusion is stable while each particle's couplings sum under
            # ~1 / (dt delta h c); particles packed far closer than a spacing (liquid pooled
            # in a cup lying on its side) exceed that and the density grows without bound.
            # The bounds are far outside any liquid state (compression at rest: g d / c^2, a
            # few percent) and turn such a cluster into a strong repulsion instead.
            rho = pt.density[i] + dt * rate
            pt.density[i] = ti.min(ti.max(rho, ti.static(DENSITY_BOUNDS[0])),
                                   ti.static(DENSITY_BOUNDS[1]))
        if ti.static(not self.smooths_velocity):
            self.commit_row(k, i, s, dt)

    @ti.func
    def force_row(self, k: ti.i32, i: ti.i32, s: ti.i32, dt: ti.f32):
        """a_i = -sum_j (q_i + q_j + Pi_ij) grad W~_ij - 2 q_i grad Psi~ + g, plus the laminar
        viscosity 2 nu sum_j (x_ij . grad W~_ij) / (|x_ij|^2 + eta^2) v_ij, then
        v_i += dt a_i, x_i + dt v_i projected onto the boundary into ``predicted``, and the
        velocity bookkeeping (no later row reads particle i).  With "continuity" the pressure
        terms come from the integrated densities and each pair's grad W~_ij at x^n is taken
        here and cached for the density-rate pass."""
        pt = self.particles
        terms = self.terms
        at = ti.static(self.pair_positions)
        st = pt.state[i]
        qi = self.pressure(i)
        vi = pt.vel[i]
        pi = at[i]
        acc = self.partial_vec[i]
        diffusion = 0.0
        kernel_sum = 0.0
        specific_force = self.specific_force[i // self.prm.particles_per_env]
        visc = ti.static(self.prm.artificial_viscosity * self.prm.sound_speed * self.prm.h)
        eta2 = ti.static(0.01 * self.prm.h2)
        for p in range(self.pair_start[k], self.pair_start[k + 1]):
            j = self.pair_j[p]
            dx = pi - at[j]
            r2 = dx.dot(dx)
            inv_r2 = 1.0 / (r2 + eta2)
            dv = vi - pt.vel[j]
            vr = dv.dot(dx)
            pij = 0.0
            if vr < 0.0:  # approaching: Monaghan's viscosity (1992), mu_ij < 0
                pij = -visc * vr * inv_r2
            g = ti.Vector([0.0, 0.0, 0.0])
            if ti.static(self.integrates_density):
                w, g = self.kernel_terms(dx, r2)
                self.pair_grad[p] = g
                if ti.static(self.resyncs_density):
                    kernel_sum += w
                    self.partial_sum[j] += w
                diff = self.diffusion_term(i, j, dx, g, inv_r2, specific_force)  # antisymmetric
                diffusion += diff
                self.partial_rho[j] -= diff
            else:
                g = self.pair_grad[p]
            term = -(qi + self.pressure(j) + pij) * g
            if ti.static(self.prm.viscosity > 0):
                # Morris et al. (1997) with rho_j ~ rho_0: m_j grad W_ij / rho_0 is g.
                term += (ti.static(2.0 * self.prm.viscosity) * dx.dot(g) * inv_r2) * dv
            acc += term
            self.partial_vec[j] -= term
        if ti.static(self.resyncs_density):
            self.diffusion_rate[i] = self.partial_rho[i] + diffusion
            self.partial_rho[i] = 0.0
            self.resync_row(i, st, kernel_sum + self.partial_sum[i])
        elif ti.static(self.integrates_density):
            self.partial_rho[i] += diffusion
        self.partial_vec[i] = ti.Vector([0.0, 0.0, 0.0])
        if st == IN_CUP or st == SPILLED:
            if st == IN_CUP and pt.wall_dist[i] < self.prm.h:
                gw = terms.wall_table(terms.wall_gradient_table, pt.wall_dist[i])
                acc -= 2.0 * qi * gw * pt.wall_normal[i]
            acc[2] -= GRAVITY
            v = vi + dt * acc
            x = pt.pos[i] + dt * v
            xn, d, nw = self.geometry.project(x, pt.pos[i], st, i // self.prm.particles_per_env,
                                              s + 1)
            pt.wall_dist[i] = d
            pt.wall_normal[i] = nw
            pt.predicted[i] = xn
        self.velocity_row(k, i, s, dt)

    @ti.func
    def resync_row(self, i: ti.i32, st: ti.i32, kernel_sum: ti.f32):
        """Row i's resync error, once its pairs' kernel sum is complete: the actual rise of
        the sum since the last force pass less the rate pass's first-order rise,
        (sum_j W~_ij)^n - (sum_j W~_ij)^(n-1) - dt sum_j v_ij . grad W~_ij(x^(n-1)).  An in-cup
        particle adds it to its cup's sum (``take_resync_shift``); a spilled one, no longer in
        a cup, takes its own."""
        previous = self.pair_sum[i]
        if previous >= 0.0:
            error = kernel_sum - previous - self.predicted_rise[i]
            if st == IN_CUP:
                e = i // self.prm.particles_per_env
                self.resync_error[e] += error
                self.resync_count[e] += 1
            elif st == SPILLED:
                rho = self.particles.density[i] + error
                self.particles.density[i] = ti.min(ti.max(rho, ti.static(DENSITY_BOUNDS[0])),
                                                   ti.static(DENSITY_BOUNDS[1]))
        self.pair_sum[i] = kernel_sum
        self.predicted_rise[i] = 0.0
        self.partial_sum[i] = 0.0
