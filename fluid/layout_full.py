"""``pair_loops="full"``: every particle sums all its neighbours, in parallel loops (the GPU way).

One substep is one kernel of parallel loops: predict, grid counting sort, candidate lists
(``substep.py``), neighbour lists + first lambda, the lambda / Delta p iterations with the
velocity update fused into the last Delta p pass, XSPH and (if enabled) vorticity confinement.
Each pair is evaluated twice, once from each side.  The Jacobi iterations read positions from
one buffer and write the other, so every particle sees its neighbours' positions of the
previous iteration.
"""

# No ``from __future__ import annotations``: Taichi reads kernel and function annotations.
import numpy as np
import taichi as ti
from numpy.typing import NDArray

from .particles import FROZEN, IN_CUP, INACTIVE, SPILLED
from .substep import SubstepLoops


@ti.data_oriented
class FullPairLoops(SubstepLoops):
    """Per-particle neighbour lists and a second Jacobi position buffer."""

    serial = False

    def allocate(self) -> None:
        N = self.prm.num_particles
        self.predicted_next = ti.Vector.field(3, ti.f32, N)  # the other x* Jacobi buffer
        self.buffers = [self.particles.predicted, self.predicted_next]
        self.neighbour_count = ti.field(ti.i32, N)
        self.neighbour_ids = ti.field(ti.i32, (N, self.prm.max_neighbours))
        self.smoothed_lam = ti.field(ti.f32, N if self.prm.smooth_lambda else 1)

    def run_step(self, pose_mats: NDArray[np.float32], n: int, dt: float,
                 out: NDArray[np.float32]) -> None:
        self.geometry.upload_poses(pose_mats)
        for k in range(n):
            self.substep(k, dt)
        self.particles.reduce(out)

    @ti.kernel
    def substep(self, s: ti.i32, dt: ti.f32):
        """One substep (its parallel loops must be top level, so it is a kernel of its own)."""
        self.substep_body(s, dt)

    @ti.func
    def substep_body(self, s: ti.i32, dt: ti.f32):
        inv_c = self.grid.inverse_cell_size()
        self.predict_and_find_neighbours(s, dt, inv_c)
        self.neighbour_lists_and_first_lambda()
        for it in ti.static(range(self.prm.solver_iterations)):
            self.jacobi_iteration(it, s, dt)
        self.xsph_and_commit()
        if ti.static(self.prm.vorticity > 0):
            self.vorticity_confinement(dt)

    @ti.func
    def neighbour_lists_and_first_lambda(self):
        """Neighbour lists (candidates within h), then lambda_i (11) of the first iteration:
        it only needs i's own list, so it shares the loop (one launch less)."""
        h2 = ti.static(self.prm.h2)
        pt = self.particles
        cand_count = ti.static(self.grid.candidate_count)
        cand_ids = ti.static(self.grid.candidate_ids)
        for i in range(self.prm.num_particles):
            st = pt.state[i]
            self.neighbour_count[i] = 0
            pt.lam[i] = 0.0
            if st == IN_CUP or st == SPILLED:
                pi = pt.predicted[i]
                cnt = 0
                for n in range(cand_count[i]):
                    j = cand_ids[i, n]
                    dv = pi - pt.predicted[j]
                    self.neighbour_ids[i, cnt] = j  # branch-free append: slot cnt is rewritten
                    cnt = ti.min(cnt + ti.cast(dv.dot(dv) < h2, ti.i32),
                                 self.prm.max_neighbours - 1)
                self.neighbour_count[i] = cnt
                pt.lam[i] = self.compute_lambda(i, pt.predicted)

    @ti.func
    def jacobi_iteration(self, it: ti.template(), s: ti.i32, dt: ti.f32):
        """Iteration ``it`` (Algorithm 1 lines 9-19): lambda_i (11), then Delta p_i (14) with
        the collision response, from buffer it % 2 into the other.  The last one also does the
        velocity update, impulses and spill bookkeeping (line 21), which only touch i."""
        P = ti.static(self.prm.particles_per_env)
        h2 = ti.static(self.prm.h2)
        last = ti.static(it == self.prm.solver_iterations - 1)
        pt = self.particles
        terms = self.terms
        src = ti.static(self.buffers[it % 2])
        dst = ti.static(self.buffers[(it + 1) % 2])
        if ti.static(it > 0):
            for i in range(self.prm.num_particles):
                st = pt.state[i]
                if st == IN_CUP or st == SPILLED:
                    pt.lam[i] = self.compute_lambda(i, src)
        if ti.static(self.prm.smooth_lambda):
            for i in range(self.prm.num_particles):
                self.smoothed_lam[i] = self.lambda_average(i, src)
            for i in range(self.prm.num_particles):
                pt.lam[i] = self.smoothed_lam[i]
        for i in range(self.prm.num_particles):
            st = pt.state[i]
            if st == IN_CUP or st == SPILLED:
                e = i // P
                pi = src[i]
                li = pt.lam[i]
                dp = ti.Vector([0.0, 0.0, 0.0])
                for n in range(self.neighbour_count[i]):
                    j = self.neighbour_ids[i, n]
                    dv = pi - src[j]
                    r2 = dv.dot(dv)
                    if ti.static(self.prm.start_gradients):
                        scorr = 0.0
                        if r2 < h2 and r2 > 1e-14:
                            scorr = terms.s_corr(terms.poly6(r2))
                        dp += terms.position_term(li, pt.lam[j], scorr,
                                                  terms.start_gradient(i, j))
                    elif r2 < h2 and r2 > 1e-14:
                        scorr = terms.s_corr(terms.poly6(r2))
                        dp += terms.position_term(li, pt.lam[j], scorr,
                                                  terms.spiky_grad(dv, ti.sqrt(r2)))
                pn = terms.apply_correction(i, st, pi, dp, li, s)
                dst[i] = pn
                if ti.static(last):
                    terms.update_velocity(i, st, e, pn, s, dt)
            elif st == FROZEN:
                dst[i] = src[i]
                if ti.static(last):
                    pt.vel_raw[i] = ti.Vector([0.0, 0.0, 0.0])

    @ti.func
    def lambda_average(self, i: ti.i32, buf: ti.template()) -> ti.f32:
        """The Shepard average of lambda around liquid particle i (``lambda_smoothing=
        "shepard"``); zero for the others."""
        pt = self.particles
        st = pt.state[i]
        out = 0.0
        if st == IN_CUP or st == SPILLED:
            w0 = self.terms.poly6(0.0)
            num = w0 * pt.lam[i]
            den = w0
            for n in range(self.neighbour_count[i]):
                j = self.neighbour_ids[i, n]
                dv = buf[i] - buf[j]
                r2 = dv.dot(dv)
                if r2 < ti.static(self.prm.h2):
                    w = self.terms.poly6(r2)
                    num += w * pt.lam[j]
                    den += w
            out = num / den
        return out

    @ti.func
    def xsph_and_commit(self):
        """XSPH viscosity (17), the SPH curl (15) and x_i = x*_i (Algorithm 1 lines 22-23)."""
        h2 = ti.static(self.prm.h2)
        pt = self.particles
        terms = self.terms
        pf = ti.static(self.buffers[self.prm.solver_iterations % 2])  # the final x*
        for i in range(self.prm.num_particles):
            st = pt.state[i]
            if st != INACTIVE:
                vi = pt.vel_raw[i]
                acc = ti.Vector([0.0, 0.0, 0.0])
                curl = ti.Vector([0.0, 0.0, 0.0])
                if st == IN_CUP or st == SPILLED:
                    pi = pf[i]
                    for n in range(self.neighbour_count[i]):
                        j = self.neighbour_ids[i, n]
                        dv = pi - pf[j]
                        r2 = dv.dot(dv)
                        if r2 < h2:
                            acc += terms.xsph_term(vi, pt.vel_raw[j], terms.poly6(r2))
                            if ti.static(self.prm.vorticity > 0):
                                if r2 > 1e-14:
                                    curl += terms.curl_term(vi, pt.vel_raw[j],
                                                            terms.spiky_grad(dv, ti.sqrt(r2)))
                terms.commit_velocity(i, st, vi, acc, curl, pf[i])

    @ti.func
    def vorticity_confinement(self, dt: ti.f32):
        """eta = grad |omega| and the confinement velocity (16)."""
        h2 = ti.static(self.prm.h2)
        pt = self.particles
        terms = self.terms
        pf = ti.static(self.buffers[self.prm.solver_iterations % 2])
        for i in range(self.prm.num_particles):
            st = pt.state[i]
            if st == IN_CUP or st == SPILLED:
                pi = pf[i]
                wi = pt.omega[i].norm()
                eta = ti.Vector([0.0, 0.0, 0.0])
                for n in range(self.neighbour_count[i]):
                    j = self.neighbour_ids[i, n]
                    dv = pi - pf[j]
                    r2 = dv.dot(dv)
                    if r2 < h2 and r2 > 1e-14:
                        eta += terms.vorticity_gradient_term(
                            wi, pt.omega[j].norm(), terms.spiky_grad(dv, ti.sqrt(r2)))
                terms.confine_vorticity(i, eta, dt)

    @ti.func
    def compute_lambda(self, i: ti.i32, buf: ti.template()) -> ti.f32:
        """lambda_i (11) from i's whole neighbour list, positions from ``buf``."""
        terms = self.terms
        pi = buf[i]
        rho = terms.poly6(0.0)
        grad_sum = ti.Vector([0.0, 0.0, 0.0])
        grad2_sum = 0.0
        # Summed inside the range tests rather than through pair_terms' zeros: the same values,
        # but the compiler fuses the multiply-adds differently, which changes the rounding.
        for n in range(self.neighbour_count[i]):
            j = self.neighbour_ids[i, n]
            dv = pi - buf[j]
            r2 = dv.dot(dv)
            if ti.static(self.prm.start_gradients):
                if r2 < self.prm.h2:
                    rho += terms.poly6(r2)
                g = terms.start_gradient(i, j)
                grad_sum += g
                grad2_sum += g.dot(g)
            elif r2 < self.prm.h2:
                rho += terms.poly6(r2)  # eq. (2)
                if r2 > 1e-14:
                    g = terms.spiky_grad(dv, ti.sqrt(r2))
                    grad_sum += g  # eq. (8), k = i
                    grad2_sum += g.dot(g)  # eq. (8), k = j
        return terms.lambda_from_sums(i, rho, grad_sum, grad2_sum)
