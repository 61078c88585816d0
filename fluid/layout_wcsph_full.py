"""``scheme="wcsph"`` on the full neighbour lists: every particle sums all its neighbours, in
parallel loops (the GPU way); the same physics as the half lists' passes (``layout_wcsph.py``).

One substep is one kernel of parallel loops: the "cup_mean" resync's shift, predict (which
does not move a particle) and the grid, neighbour lists within h, with "summation" a density
loop, a force loop (each particle's acceleration from its list, the diffusion's rate and the
pairs' kernel sum), an integration loop (v += dt a, x + dt v projected onto the boundary and
the shared velocity bookkeeping), with "continuity" the density-rate loop (the resync error,
then rho~ += dt d rho~/dt with the new velocities), and the commit or XSPH.  Each loop reads
only what the loops before it wrote, so no particle sees a neighbour's update of the same
loop: the force loop writes the new velocities to their own field, and the rate loop takes
each pair's grad W~_ij at x^n again, which the half lists cache instead.
"""

# No ``from __future__ import annotations``: Taichi reads kernel and function annotations.
import taichi as ti

from .layout_full import FullPairLoops
from .layout_wcsph import DENSITY_BOUNDS, WcsphTerms
from .params import GRAVITY
from .particles import IN_CUP, INACTIVE, SPILLED


@ti.data_oriented
class WcsphFullLoops(WcsphTerms, FullPairLoops):
    """WCSPH on per-particle neighbour lists (parallel loops; CUDA's layout, also runs on CPU)."""

    def allocate(self) -> None:
        super().allocate()
        N = self.prm.num_particles
        self.velocity_next = ti.Vector.field(3, ti.f32, N)  # v^n + dt a^n, the force loop's
        # "cup_mean" resync: the pairs' kernel sum at this force loop, and a spilled particle's
        # own error, which the rate loop applies (the force loop still reads the densities).
        n = N if self.resyncs_density else 1
        self.kernel_sum = ti.field(ti.f32, n)
        self.own_error = ti.field(ti.f32, n)

    @ti.func
    def substep_body(self, s: ti.i32, dt: ti.f32):
        self.start_substep(s, dt)
        self.neighbour_lists()
        if ti.static(not self.integrates_density):
            self.density_loop()
        self.force_loop(dt)
        self.integration_loop(s, dt)
        if ti.static(self.integrates_density):
            self.density_rate_loop(dt)
        if ti.static(self.smooths_velocity):
            self.xsph_and_commit()
        else:
            self.commit_loop()
        if ti.static(self.prm.vorticity > 0):
            self.vorticity_confinement(dt)

    @ti.func
    def neighbour_lists(self):
        """Each moving particle's candidates within h of its predicted position (which with
        "continuity" is x^n projected onto the boundary), as the half lists' pairs."""
        h2 = ti.static(self.prm.h2)
        pt = self.particles
        at = ti.static(pt.predicted)
        cand_count = ti.static(self.grid.candidate_count)
        cand_ids = ti.static(self.grid.candidate_ids)
        for i in range(self.prm.num_particles):
            st = pt.state[i]
            self.neighbour_count[i] = 0
            if st == IN_CUP or st == SPILLED:
                pi = at[i]
                cnt = 0
                for n in range(cand_count[i]):
                    j = cand_ids[i, n]
                    dv = pi - at[j]
                    self.neighbour_ids[i, cnt] = j  # branch-free append: slot cnt is rewritten
                    cnt = ti.min(cnt + ti.cast(dv.dot(dv) < h2, ti.i32),
                                 self.prm.max_neighbours - 1)
                self.neighbour_count[i] = cnt

    @ti.func
    def density_loop(self):
        """"summation": rho~_i = sum_j W~_ij + Psi~(d_i) and q_i into ``lam``."""
        pt = self.particles
        terms = self.terms
        for i in range(self.prm.num_particles):
            st = pt.state[i]
            q = 0.0
            if st == IN_CUP or st == SPILLED:
                pi = pt.predicted[i]
                rho = terms.poly6(0.0)
                for n in range(self.neighbour_count[i]):
                    dx = pi - pt.predicted[self.neighbour_ids[i, n]]
                    w, _ = self.kernel_terms(dx, dx.dot(dx))
                    rho += w
                if st == IN_CUP and pt.wall_dist[i] < self.prm.h:
                    rho += terms.wall_table(terms.wall_density_table, pt.wall_dist[i])
                q = self.pressure_term(rho, st)
            pt.lam[i] = q

    @ti.func
    def force_loop(self, dt: ti.f32):
        """v_i^n + dt a_i (``WcsphHalfLoops.force_row``'s acceleration) into ``velocity_next``;
        with "continuity" also the diffusion's rate and, with the resync, the kernel sum."""
        pt = self.particles
        terms = self.terms
        at = ti.static(self.pair_positions)
        for i in range(self.prm.num_particles):
            st = pt.state[i]
            if st == IN_CUP or st == SPILLED:
                qi = self.pressure(i)
                vi = pt.vel[i]
                pi = at[i]
                acc = ti.Vector([0.0, 0.0, 0.0])
                diffusion = 0.0
                kernel_sum = 0.0
                specific_force = self.specific_force[i // self.prm.particles_per_env]
                for n in range(self.neighbour_count[i]):
                    j = self.neighbour_ids[i, n]
                    dx = pi - at[j]
                    r2 = dx.dot(dx)
                    w, g = self.kernel_terms(dx, r2)
                    term, diff = self.pair_force(i, j, dx, r2, g, vi, qi, specific_force)
                    acc += term
                    diffusion += diff
                    kernel_sum += w
                if st == IN_CUP and pt.wall_dist[i] < self.prm.h:
                    gw = terms.wall_table(terms.wall_gradient_table, pt.wall_dist[i])
                    acc -= 2.0 * qi * gw * pt.wall_normal[i]
                acc[2] -= GRAVITY
                self.velocity_next[i] = vi + dt * acc
                if ti.static(self.integrates_density):
                    self.diffusion_rate[i] = diffusion
                if ti.static(self.resyncs_density):
                    self.kernel_sum[i] = kernel_sum
                    self.own_error[i] = self.resync_error_of(i, st, kernel_sum)
            elif ti.static(self.resyncs_density):
                self.kernel_sum[i] = -1.0  # not moving: the next force loop only records
                self.own_error[i] = 0.0

    @ti.func
    def resync_error_of(self, i: ti.i32, st: ti.i32, kernel_sum: ti.f32) -> ti.f32:
        """``WcsphHalfLoops.resync_row``'s error: an in-cup particle's goes to its cup's sum
        (returns 0), a spilled one's is returned for the rate loop to apply."""
        own = 0.0
        previous = self.pair_sum[i]
        if previous >= 0.0:
            error = kernel_sum - previous - self.predicted_rise[i]
            if st == IN_CUP:
                e = i // self.prm.particles_per_env
                ti.atomic_add(self.resync_error[e], error)
                ti.atomic_add(self.resync_count[e], 1)
            else:
                own = error
        return own

    @ti.func
    def integration_loop(self, s: ti.i32, dt: ti.f32):
        """x_i + dt v_i projected onto the boundary into ``predicted``, and the velocity
        bookkeeping (impulse on the cup, spill and freeze)."""
        pt = self.particles
        for i in range(self.prm.num_particles):
            st = pt.state[i]
            if st == IN_CUP or st == SPILLED:
                e = i // self.prm.particles_per_env
                x = pt.pos[i] + dt * self.velocity_next[i]
                xn, d, nw = self.geometry.project(x, pt.pos[i], st, e, s + 1)
                pt.wall_dist[i] = d
                pt.wall_normal[i] = nw
                pt.predicted[i] = xn
                self.terms.update_velocity(i, st, e, xn, s, dt)
            else:
                pt.vel_raw[i] = ti.Vector([0.0, 0.0, 0.0])

    @ti.func
    def density_rate_loop(self, dt: ti.f32):
        """``WcsphHalfLoops.density_rate_row`` per particle: rho~_i += dt (sum_j (v_i - v_j) .
        grad W~_ij(x^n) + the diffusion's rate), with the resync a spilled particle's own
        error first."""
        pt = self.particles
        at = ti.static(self.pair_positions)
        for i in range(self.prm.num_particles):
            vi = pt.vel_raw[i]
            pi = at[i]
            rate = 0.0
            for n in range(self.neighbour_count[i]):  # empty unless moving at the force loop
                j = self.neighbour_ids[i, n]
                dx = pi - at[j]
                _, g = self.kernel_terms(dx, dx.dot(dx))
                rate += (vi - pt.vel_raw[j]).dot(g)
            if ti.static(self.resyncs_density):
                self.pair_sum[i] = self.kernel_sum[i]
                self.predicted_rise[i] = dt * rate
            st = pt.state[i]
            if st == IN_CUP or st == SPILLED:
                rho = pt.density[i]
                if ti.static(self.resyncs_density):
                    rho = ti.min(ti.max(rho + self.own_error[i], ti.static(DENSITY_BOUNDS[0])),
                                 ti.static(DENSITY_BOUNDS[1]))
                rho += dt * (rate + self.diffusion_rate[i])
                pt.density[i] = ti.min(ti.max(rho, ti.static(DENSITY_BOUNDS[0])),
                                       ti.static(DENSITY_BOUNDS[1]))

    @ti.func
    def commit_loop(self):
        """x_i = x*_i, v_i = the updated velocity (no XSPH)."""
        pt = self.particles
        zero = ti.Vector([0.0, 0.0, 0.0])
        for i in range(self.prm.num_particles):
            st = pt.state[i]
            if st != INACTIVE:
                self.terms.commit_velocity(i, st, pt.vel_raw[i], zero, zero, pt.predicted[i])
