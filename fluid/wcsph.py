"""Weakly compressible SPH (Monaghan 1994, 2005), the ``"wcsph"`` scheme: :class:`WCSPHFluid`.

The pressure is a force from a stiff equation of state instead of PBF's position projection,
so a sloshing liquid keeps far more of its energy (``docs/liquid.md``).  With the normalised
kernels W~ = W / S0 of ``constraints.py`` (m_j grad W_ij / rho_0 = grad W~_ij) and rho~ =
rho / rho_0 (``layout_wcsph.py`` has the passes):

* equation of state: p_i / rho_0 = c^2 max(rho~_i - 1, 0) (``sound_speed`` c);
* momentum: a_i = -sum_j (q_i + q_j + Pi_ij) grad W~_ij - 2 q_i grad Psi~(d_i) + g with
  q = p / (rho_0 rho~^2), the wall's virtual particles Psi~, and Monaghan's artificial
  viscosity Pi_ij = -alpha c h (v_ij . x_ij) / (|x_ij|^2 + 0.01 h^2) for approaching pairs
  (``artificial_viscosity`` alpha);
* laminar viscosity (Morris, Fox & Zhu 1997): a_i += 2 nu sum_j (x_ij . grad W~_ij) /
  (|x_ij|^2 + 0.01 h^2) v_ij (``viscosity`` nu; free-slip walls);
* density (``density_mode``): "summation" rho~_i = sum_j W~_ij + Psi~(d_i), or "continuity"
  (default) d rho~_i/dt = sum_j v_ij . grad W~_ij plus the delta-SPH diffusion of Molteni &
  Colagrossi 2009 with Fourtakas et al.'s (2019) hydrostatic correction, delta h c sum_j
  2 (rho~_j - rho~_i - (rho~H_j - rho~H_i)) x_ji . grad W~_ij / |x_ij|^2
  (``density_diffusion`` delta; h is the kernel radius, so this delta is half the papers'),
  and with ``density_resync`` "cup_mean" (the default) the first-order error of the pairs'
  part, e_i = (sum_j W~_ij)^n - (sum_j W~_ij)^(n-1) - dt sum_j v_ij . grad W~_ij(x^(n-1)),
  averaged over each cup's particles and added to all of them one substep later;
* integration: symplectic Euler, v += dt a(x, v), x += dt v, then the boundary projection as
  a safety net and XSPH (off by default).

Time-step rule: as PBF's (``fluid.pbf``: n substeps per step from the substep cap, the wall
travel and the liquid CFL max|v| dt <= s / 2, capped at ``max_substeps``), with the substep
cap also bounded by the acoustic CFL condition dt <= C h / c (``acoustic_courant`` C, 0.65 by
default) and the viscous one dt <= 0.125 (h / 2)^2 / nu (:meth:`WCSPHConfig.substep_cap`); no
iterations.  At the defaults (s = 5 mm, h = 2.4 s, c = 3.1 m/s) that is 2.5 ms, 4 substeps per
10 ms step, about 1.3x PBF's substeps in a carried cup.  Both pair layouts: the half lists on
one CPU thread (``layout_wcsph.py``), the full lists in parallel loops for CUDA
(``layout_wcsph_full.py``).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from .configuration_wcsph import WCSPHConfig
from .layout_wcsph import WcsphHalfLoops
from .layout_wcsph_full import WcsphFullLoops
from .params import GRAVITY
from .solver import LiquidSolver, ResetExtra
from .substep import SubstepLoops

__all__ = ["WCSPHConfig", "WCSPHFluid"]


class WCSPHFluid(LiquidSolver):
    """Batched WCSPH liquid in one cup per environment.

    Takes :class:`~fluid.solver.LiquidSolver`'s arguments; the scheme's settings are a
    :class:`~fluid.configuration_wcsph.WCSPHConfig` (``config=``) or its fields as keyword
    overrides, e.g. ``WCSPHFluid(cavity, fill_height=0.06, sound_speed=8.0)``.  With
    ``density_mode="continuity"`` the density is state: :meth:`reset` starts it hydrostatic,
    rho~ = 1 + g depth / c^2, and :meth:`state_dict` carries it, the wall's part of it and
    the cups' velocities (which the density diffusion's reference needs).
    """

    scheme: ClassVar[str] = "wcsph"
    config_class: ClassVar[type[WCSPHConfig]] = WCSPHConfig
    config: WCSPHConfig
    loops: WcsphHalfLoops | WcsphFullLoops

    def _layout(self) -> type[SubstepLoops]:
        return WcsphHalfLoops if self.half else WcsphFullLoops

    def _substep_cap(self) -> float:
        return self.config.substep_cap()

    @property
    def sound_speed(self) -> float:
        return float(self.config.sound_speed)

    @property
    def integrates_density(self) -> bool:
        return self.config.integrates_density

    def _init_host_state(self) -> None:
        super()._init_host_state()
        self._cup_velocity = np.zeros((self.num_envs, 3), np.float64)  # m/s over the last step

    # ------------------------------------------------------------------ reset
    def _reset_begin(self, first: bool) -> ResetExtra:
        if not self.integrates_density:
            return None
        pt = self.particles
        return {"density": np.ones(self.N, np.float32) if first else pt.density.to_numpy()}

    def _reset_env(self, extra: ResetExtra, e: int, body: NDArray[np.float64],
                   fill: float) -> None:
        if extra is None:
            return
        P, density = self.P, extra["density"]
        self._cup_velocity[e] = 0.0
        # At rest: rest density plus the hydrostatic compression g depth / c^2.
        depth = np.maximum(fill - body[:, 2] + self.cavity_offset[e], 0.0)
        density[e * P: (e + 1) * P] = 1.0
        density[e * P: e * P + len(body)] = 1.0 + GRAVITY * depth / self.sound_speed**2

    def _reset_end(self, extra: ResetExtra, envs: NDArray[np.int64]) -> None:
        if extra is None:
            return
        P, pt = self.P, self.particles
        pt.density.from_numpy(extra["density"])
        wall_psi = pt.wall_psi.to_numpy()
        for e in envs:
            # The hydrostatic start stands for the whole density; the wall's part at the
            # first substep is only recorded, so later changes of it are tracked.
            wall_psi[e * P: (e + 1) * P] = -1.0
        pt.wall_psi.from_numpy(wall_psi)
        if self.loops.resyncs_density:
            # Likewise the pairs' kernel sum: the first force pass only records it.
            lp = self.loops
            pair_sum, rise = lp.pair_sum.to_numpy(), lp.predicted_rise.to_numpy()
            error, count = lp.resync_error.to_numpy(), lp.resync_count.to_numpy()
            for e in envs:
                pair_sum[e * P: (e + 1) * P] = -1.0
                rise[e * P: (e + 1) * P] = 0.0
                error[e], count[e] = 0.0, 0
            lp.pair_sum.from_numpy(pair_sum)
            lp.predicted_rise.from_numpy(rise)
            lp.resync_error.from_numpy(error)
            lp.resync_count.from_numpy(count)

    # ------------------------------------------------------------------ step
    def _before_substeps(self, poses: NDArray[np.float64], dt: float) -> None:
        if not self.integrates_density:
            return
        velocity = (poses[:, :3] - self._prev_pose[:, :3].astype(np.float64)) / dt
        acceleration = np.nan_to_num((velocity - self._cup_velocity) / dt)
        # Past g the liquid is not near rest in its cup; the diffusion's reference stays
        # bounded when a cup is jerked.
        norm = np.linalg.norm(acceleration, axis=1, keepdims=True)
        acceleration *= np.minimum(1.0, GRAVITY / np.maximum(norm, 1e-12))
        self.loops.set_cup_acceleration(acceleration)
        self._cup_velocity = velocity.astype(np.float32).astype(np.float64)  # as stored

    def _held_step(self) -> None:
        if self.integrates_density:
            self._cup_velocity[:] = np.nan  # a held step: no acceleration across it

    def particle_volumes(self) -> NDArray[np.float64]:
        """m_i / rho_i = s^3 / rho~_i with the integrated density; the summed one falls short
        within a kernel radius of the surface, so "summation" keeps the rest volume s^3."""
        volumes = super().particle_volumes()
        if self.integrates_density:
            density = self.particles.density.to_numpy().astype(np.float64)
            volumes = volumes / density.reshape(self.num_envs, self.P)
        return volumes

    # ------------------------------------------------------------------ state
    def _extra_state(self) -> dict[str, NDArray]:
        if not self.integrates_density:
            return {}
        E, P, pt = self.num_envs, self.P, self.particles
        state = {"density": pt.density.to_numpy().reshape(E, P),
                 "wall_psi": pt.wall_psi.to_numpy().reshape(E, P),
                 "cup_velocity": self._cup_velocity.astype(np.float32)}
        if self.loops.resyncs_density:
            lp = self.loops
            state |= {"pair_sum": lp.pair_sum.to_numpy().reshape(E, P),
                      "predicted_rise": lp.predicted_rise.to_numpy().reshape(E, P),
                      "resync_error": lp.resync_error.to_numpy(),
                      "resync_count": lp.resync_count.to_numpy()}
        return state

    def _extra_state_shapes(self) -> dict[str, tuple[int, ...]]:
        if not self.integrates_density:
            return {}
        E, P = self.num_envs, self.P
        shapes = {"density": (E, P), "wall_psi": (E, P), "cup_velocity": (E, 3)}
        if self.loops.resyncs_density:
            shapes |= {"pair_sum": (E, P), "predicted_rise": (E, P), "resync_error": (E,),
                       "resync_count": (E,)}
        return shapes

    def _load_extra_state(self, arrs: dict[str, NDArray]) -> None:
        if not self.integrates_density:
            return
        pt = self.particles
        pt.density.from_numpy(arrs["density"].astype(np.float32).reshape(-1))
        pt.wall_psi.from_numpy(arrs["wall_psi"].astype(np.float32).reshape(-1))
        if self.loops.resyncs_density:
            lp = self.loops
            lp.pair_sum.from_numpy(arrs["pair_sum"].astype(np.float32).reshape(-1))
            lp.predicted_rise.from_numpy(arrs["predicted_rise"].astype(np.float32).reshape(-1))
            lp.resync_error.from_numpy(arrs["resync_error"].astype(np.float32))
            lp.resync_count.from_numpy(arrs["resync_count"].astype(np.int32))
        self._cup_velocity = arrs["cup_velocity"].astype(np.float64)
