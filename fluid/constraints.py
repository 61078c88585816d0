"""The PBF solver's physics, written once: Macklin & Mueller 2013, "Position Based Fluids".

Both pair layouts call these Taichi functions; a layout only decides how the neighbour sums are
looped (``layout_full.py``: every particle sums all its neighbours; ``layout_half.py``: each
pair is evaluated once and its mirrored term scattered to the other particle).  Equation
numbers refer to the paper.

Kernels are normalised by the rest-lattice sum S0 (``_sph.py``): W~ = W / S0, so that with
m_j / rho_0 = s^3 the density constraint (1) C_i = rho_i / rho_0 - 1 with the SPH estimate (2)
reads C_i = sum_j W~_ij + Psi~(d_i) - 1, where Psi~ is the density of a virtual particle lattice
behind the nearest cavity wall at distance d_i (tabulated per solver, ``_sph.wall_tables``).
That makes C exactly zero in the rest lattice and every tuning constant scale free; lambda is
then in m^2 and a position correction sum_j lambda grad W~ in m.
"""

# No ``from __future__ import annotations``: Taichi reads kernel and function annotations.
import numpy as np
import taichi as ti
from numpy.typing import NDArray

from .geometry import CupGeometry
from .params import GRAVITY, SolverParams
from .particles import FROZEN, IN_CUP, SPILLED, ParticleFields


@ti.data_oriented
class PBFConstraints:
    """Kernels, density constraint, position correction, velocity update, XSPH, vorticity."""

    def __init__(self, prm: SolverParams, particles: ParticleFields,
                 geometry: CupGeometry) -> None:
        self.prm = prm
        self.particles = particles
        self.geometry = geometry
        n = prm.wall_table_size
        self.wall_density_table = ti.field(ti.f32, n + 1)  # Psi~(d), d = k h / n
        self.wall_gradient_table = ti.field(ti.f32, n + 1)  # grad Psi~ . n_in (1/m, < 0)

    def upload_wall_tables(self, density: NDArray[np.float32],
                           gradient: NDArray[np.float32]) -> None:
        self.wall_density_table.from_numpy(density)
        self.wall_gradient_table.from_numpy(gradient)

    # ================================================================== kernels
    @ti.func
    def poly6(self, r2: ti.f32) -> ti.f32:
        """W~_ij for r^2 = r2 < h^2: the poly6 density kernel over S0, eq. (2)."""
        x = self.prm.h2 - r2
        return self.prm.c_poly6 * x * x * x

    @ti.func
    def spiky_grad(self, d, r: ti.f32):
        """grad_i W~_ij (1/m) of the spiky kernel for d = p_i - p_j, r = |d| in (0, h)."""
        x = self.prm.h - r
        return -self.prm.c_spiky * x * x / r * d

    @ti.func
    def s_corr(self, w: ti.f32) -> ti.f32:
        """Artificial pressure, eq. (13): s_corr = -k (W(r) / W(dq))^n, n = 4, for a pair of
        poly6 weight w; k is scaled by 1 / G0 (see ``params.py``)."""
        sc = w / self.prm.scorr_w_dq
        sc2 = sc * sc
        return self.prm.scorr_coef * sc2 * sc2

    @ti.func
    def pair_terms(self, dv):
        """W~_ij (2), grad_i W~_ij (8) and s_corr (13) of the pair at offset dv = p_i - p_j;
        all zero beyond h, the gradient and s_corr zero at r = 0."""
        r2 = dv.dot(dv)
        w = 0.0
        g = ti.Vector([0.0, 0.0, 0.0])
        scorr = 0.0
        if r2 < self.prm.h2:
            w = self.poly6(r2)
            if r2 > 1e-14:
                g = self.spiky_grad(dv, ti.sqrt(r2))
                scorr = self.s_corr(w)
        return w, g, scorr

    @ti.func
    def start_gradient(self, i: ti.i32, j: ti.i32):
        """grad_i W~_ij at the substep's start positions x^n (zero beyond h and at r = 0): the
        constraint direction of ``constraint_gradients="start"`` (SHAKE), which a Jacobi
        iteration moves along while it evaluates C at the iterate."""
        d = self.particles.pos[i] - self.particles.pos[j]
        r2 = d.dot(d)
        g = ti.Vector([0.0, 0.0, 0.0])
        if r2 < self.prm.h2 and r2 > 1e-14:
            g = self.spiky_grad(d, ti.sqrt(r2))
        return g

    @ti.func
    def wall_table(self, table: ti.template(), d: ti.f32) -> ti.f32:
        """Linear interpolation of a wall table at wall distance d (m), clamped to [0, h]."""
        n = ti.static(self.prm.wall_table_size)
        u = ti.min(ti.max(d / self.prm.h, 0.0), 1.0) * n
        k = ti.min(ti.cast(ti.floor(u), ti.i32), n - 1)
        a = u - k
        return table[k] * (1.0 - a) + table[k + 1] * a

    # ================================================================== Algorithm 1, lines 1-4
    @ti.func
    def predict(self, i: ti.i32, st: ti.i32, e: ti.i32, s: ti.i32, dt: ti.f32):
        """v_i += dt g; x*_i = x_i + dt v_i; then the boundary projection at the end pose s + 1
        (collision response, line 14).  Records the free prediction, the wall distance and
        normal; returns x*_i."""
        pt = self.particles
        v = pt.vel[i]
        v[2] -= GRAVITY * dt
        p = pt.pos[i] + dt * v
        pt.predicted_free[i] = p
        p, d, nw = self.geometry.project(p, pt.pos[i], st, e, s + 1)
        pt.wall_dist[i] = d
        pt.wall_normal[i] = nw
        return p

    # ================================================================== constraint solve
    @ti.func
    def lambda_from_sums(self, i: ti.i32, rho: ti.f32, grad_sum, grad2_sum: ti.f32) -> ti.f32:
        """lambda_i, eq. (11), from i's neighbour sums: rho = sum_j W~_ij (self term included,
        eq. (2)), grad_sum = sum_j grad_i W~_ij and grad2_sum = sum_j |grad_i W~_ij|^2 (the
        k = i and k = j gradients of eq. (8)); adds the wall's density and gradient terms."""
        pt = self.particles
        rho_w = rho
        grad_i = grad_sum
        if pt.state[i] == IN_CUP and pt.wall_dist[i] < self.prm.h:
            rho_w += self.wall_table(self.wall_density_table, pt.wall_dist[i])
            grad_i += self.wall_table(self.wall_gradient_table, pt.wall_dist[i]) * pt.wall_normal[i]
        # Eq. (1), unilateral (compression only): a free surface must not pull particles in.
        c = ti.max(rho_w - 1.0, 0.0)
        # Eq. (11): relaxation epsilon (constraint force mixing) in the denominator.
        return -c / (grad_i.dot(grad_i) + grad2_sum + self.prm.relaxation_eps)

    @ti.func
    def position_term(self, lam_i: ti.f32, lam_j: ti.f32, scorr: ti.f32, grad):
        """The pair's share of Delta p_i, eq. (14): (lambda_i + lambda_j + s_corr) grad_i W~_ij
        (eq. (12) plus the artificial pressure (13)); Delta p_j gets minus this."""
        return (lam_i + lam_j + scorr) * grad

    @ti.func
    def apply_correction(self, i: ti.i32, st: ti.i32, p, dp_pairs, lam_i: ti.f32, s: ti.i32):
        """x*_i + Delta p_i (eq. (14)) for liquid particle i: the pairs' part plus the wall's
        (lambda_i grad Psi~), capped at max_dp, then projected to the boundary (line 14;
        wall distance and normal updated)."""
        pt = self.particles
        dp = dp_pairs
        if st == IN_CUP and pt.wall_dist[i] < self.prm.h:
            grad_w = self.wall_table(self.wall_gradient_table, pt.wall_dist[i])
            dp += lam_i * grad_w * pt.wall_normal[i]
        dl = dp.norm()
        if dl > self.prm.max_dp:
            dp *= self.prm.max_dp / dl
        pn, d, nw = self.geometry.project(p + dp, pt.pos[i], st, i // self.prm.particles_per_env,
                                          s + 1)
        pt.wall_dist[i] = d
        pt.wall_normal[i] = nw
        return pn

    # ================================================================== Algorithm 1, lines 20-24
    @ti.func
    def update_velocity(self, i: ti.i32, st: ti.i32, e: ti.i32, p, s: ti.i32, dt: ti.f32):
        """v_i = (x*_i - x_i) / dt (line 21) into vel_raw, the cup's impulse on the liquid, and
        the spill and freeze bookkeeping of moving particle i at its final x*_i = p."""
        pt = self.particles
        v = (p - pt.pos[i]) / dt
        vn = v.norm()
        if vn > self.prm.max_speed:  # safety net against rare projection spikes
            v *= self.prm.max_speed / vn
        if st == IN_CUP:
            # Everything that moved p away from the free prediction is the cup acting on the
            # liquid (inter-particle corrections are pairwise antisymmetric and central, so
            # they cancel in the sums of force and torque).
            j_imp = self.prm.particle_mass * (p - pt.predicted_free[i]) / dt
            pt.impulse[i] += j_imp
            pt.torque_impulse[i] += (p - self.geometry.origin(s + 1, e)).cross(j_imp)
            q = self.geometry.to_local(p, e, s + 1)
            r = ti.sqrt(q[0] * q[0] + q[1] * q[1])
            hr = self.geometry.rim_height[e]
            rr = self.geometry.rim_radius[e]
            if (q[2] > hr and r > rr) or q[2] > hr + rr or q[2] < -self.prm.h:
                pt.state[i] = SPILLED
                pt.rest_count[i] = 0
        else:
            if v.norm() < self.prm.rest_speed:
                pt.rest_count[i] += 1
                if pt.rest_count[i] >= self.prm.rest_substeps:
                    pt.state[i] = FROZEN
                    v = ti.Vector([0.0, 0.0, 0.0])
            else:
                pt.rest_count[i] = 0
        pt.vel_raw[i] = v

    @ti.func
    def xsph_term(self, v_i, v_j, w: ti.f32):
        """The pair's share of the XSPH sum, eq. (17): v_ij W_ij with v_ij = v_j - v_i (the
        mirrored share, for j, is minus this)."""
        return (v_j - v_i) * w

    @ti.func
    def curl_term(self, v_i, v_j, grad):
        """The pair's share of the SPH curl, eq. (15): (v_i - v_j) x grad_i W~_ij estimates
        +curl v at i (symmetric in i, j)."""
        return (v_i - v_j).cross(grad)

    @ti.func
    def commit_velocity(self, i: ti.i32, st: ti.i32, v, xsph_sum, curl, p):
        """End of a substep for particle i: v_i + c sum_j v_ij W_ij (XSPH, eq. (17)), the SPH
        curl omega_i (15), and x_i = x*_i (line 23)."""
        pt = self.particles
        vi = v
        if st == IN_CUP or st == SPILLED:
            if ti.static(self.prm.vorticity > 0):
                pt.omega[i] = curl
            vi += self.prm.xsph * xsph_sum
        elif ti.static(self.prm.vorticity > 0):
            pt.omega[i] = ti.Vector([0.0, 0.0, 0.0])
        pt.vel[i] = vi
        pt.pos[i] = p

    @ti.func
    def vorticity_gradient_term(self, omega_i: ti.f32, omega_j: ti.f32, grad):
        """The pair's share of eta = grad |omega|_i, eq. (16): (|omega_j| - |omega_i|) grad_i W~_ij
        (the mirrored share is plus this: both factors flip sign)."""
        return (omega_j - omega_i) * grad

    @ti.func
    def confine_vorticity(self, i: ti.i32, eta, dt: ti.f32):
        """Vorticity confinement, eq. (16): v_i += dt epsilon (N x omega_i), N = eta / |eta|."""
        pt = self.particles
        en = eta.norm()
        if en > 1e-9:
            pt.vel[i] += dt * self.prm.vorticity * (eta / en).cross(pt.omega[i])
