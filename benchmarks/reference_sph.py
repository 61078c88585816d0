"""The liquid's first slosh mode and steady tilt against SPlisHSPlasH's DFSPH, the same cylinders.

    python benchmarks/reference_sph.py --cylinders 0.035:0.07 0.025:0.06 --schemes pbf wcsph

For each cylinder ``RADIUS:FILL`` (metres), the same checks as ``benchmarks/fluid_fidelity.py``
run in SPlisHSPlasH (the reference SPH solver, ``pip install pysplishsplash==2.19.0``, or the
``reference`` extra) and in each of ``--schemes``, at one particle spacing: the ring-down of the
first mode after the cup moves 5 mm sideways (``fluid.validation.free_decay``: frequency f1 and
damping ratio zeta against w^2 = g k tanh(k h), k = 1.8412 / R) and the free-surface tilt under
a steady sideways acceleration (``fluid.validation.steady_tilt``, against atan(a / g)).  The
wall time of those two (settling excluded) over the liquid time they simulate is printed beside.

The reference is DFSPH (Bender & Koschier) with volume-map walls (Bender et al. 2019) of a closed
cylinder mesh, cubic spline kernel, standard viscosity at water's 1e-6 m^2/s (none at the walls),
fixed 1 ms steps, ten per 10 ms host step, 0.01 % density and 0.1 % divergence tolerance, one
OpenMP thread.  The solver's and the viscosity's settings sit in the scene's blocks named after
them (2.16 and later ignore them elsewhere, silently), and ``SplashBackend`` reads them back from
the loaded simulation and stops if one differs.  Its walls do not move: the reference runs in
the cup's frame, where the cup's motion is the liquid's velocity changing by minus the cup's at
every host step (``CupFrameLiquid``).  Our solvers see the cup move linearly within each host
step, so that is the same motion.  The reference runs in a subprocess (its
bindings need ``LD_PRELOAD``, and its OpenMP threads stay apart from Taichi's); with
``--reference-python`` that subprocess can use another environment's interpreter.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

import fluid
from fluid import validation
from fmb_tasks import cli

REFERENCE_VERSION = "2.19.0"
REFERENCE_DT = 0.001  # s, the reference's fixed time step
# The wheel bundles its own GL dispatch library, which clashes with the system's one and makes
# the import segfault unless the system's is loaded first.
GL_DISPATCH = "/lib/x86_64-linux-gnu/libGLdispatch.so.0"
WORKER = "_reference-worker"  # argv[1] of the subprocess that runs the reference
RIM_ABOVE_FILL = 0.05  # m, as fluid_fidelity's cavity: the rim is 5 cm above the fill
# Particle radii from the walls to the sampled liquid's centres: a gap of two radii.
START_OFF_WALL = 3
STOP_AT_NEVER = 1e9  # s, stopAt while the driver steps the reference
# Scene keys of the settings that SplashBackend reads back, and their parameter ids' names.
DFSPH_SETTINGS = {"maxError": "MAX_ERROR", "maxErrorV": "MAX_ERROR_V"}
VISCOSITY_SETTINGS = {"viscosity": "VISCOSITY_COEFFICIENT",
                      "viscosityBoundary": "VISCOSITY_COEFFICIENT_BOUNDARY"}


@dataclass
class Args:
    cylinders: list[str] = field(default_factory=lambda: ["0.035:0.07", "0.025:0.06"])
    """Each RADIUS:FILL in metres (inner radius, fill height above the floor)."""
    schemes: list[str] = field(default_factory=lambda: ["pbf", "wcsph"])
    """Our schemes to run beside the reference (``fluid.SCHEMES``)."""
    spacing: float = 0.005
    """Particle rest spacing (m), both solvers: the rest volume of a particle is its cube."""
    seconds: float = 2.0
    """Length of the free decay recorded after the cup stops (s)."""
    acceleration: float = 2.0
    amplitude: float = 0.005
    """The sideways move (m) that starts the free decay."""
    settle_seconds: float = 0.5
    """Our liquid at rest before the checks (as fluid_fidelity)."""
    reference_settle_seconds: float = 1.0
    """The reference's settling: its sampled column starts taller than the fill (it is kept
    off the wall) and drops; velocities are zeroed every 50 ms over the first 70 %."""
    tilt: bool = True
    reference: bool = True
    """Run the reference (off: our schemes only)."""
    reference_python: str = ""
    """Interpreter that has pysplishsplash (default: this one)."""
    threads: int = 1
    """OpenMP threads of the reference."""
    workdir: str = ""
    """Folder for the reference's scenes and caches (default: a temporary one)."""


@dataclass(frozen=True)
class Cylinder:
    radius: float
    fill: float

    @staticmethod
    def parse(text: str) -> Cylinder:
        radius, colon, fill = text.partition(":")
        try:
            if not colon:
                raise ValueError
            cylinder = Cylinder(float(radius), float(fill))
        except ValueError:
            raise ValueError(f"cylinder {text!r}: expected RADIUS:FILL in metres, e.g. "
                             f"0.035:0.07") from None
        if cylinder.radius <= 0 or cylinder.fill <= 0:
            raise ValueError(f"cylinder {text!r}: radius and fill must be positive")
        return cylinder

    @property
    def label(self) -> str:
        return f"R {self.radius * 100:.1f} / h {self.fill * 100:.1f} cm"


# ------------------------------------------------------------------ the reference's scene
def particle_radius(spacing: float) -> float:
    """The reference's particle radius (m) for a liquid of rest spacing ``spacing``: it samples
    meshes on a lattice of spacing 2 r and gives each particle the volume (2 r)^3 (which
    ``SplashBackend`` checks: 2.16 gave 0.8 (2 r)^3)."""
    return spacing / 2


def _layout(radius: float, fill: float, spacing: float) -> tuple[float, float, float, float]:
    """(offset, radius, height) of the sampled liquid column and the closed cylinder's
    height.  The sampling keeps centres one particle radius inside the column's mesh, so they
    start ``START_OFF_WALL`` radii off the wall and floor."""
    offset = (START_OFF_WALL - 1) * particle_radius(spacing)
    inner = radius - offset
    if inner < 2 * spacing:
        raise ValueError(f"radius {radius} m is too small for spacing {spacing} m")
    column = fill * (radius / inner) ** 2
    # The lid only has to clear the column before it drops (the liquid never reaches it).
    return offset, inner, column, max(fill + RIM_ABOVE_FILL, column + 2 * offset)


def cylinder_height(radius: float, fill: float, spacing: float) -> float:
    """Inner height (m) of the closed cylinder that ``write_scene`` writes."""
    return _layout(radius, fill, spacing)[3]


def write_scene(folder: str | Path, radius: float, fill: float, spacing: float,
                dt: float = REFERENCE_DT,
                viscosity: float = fluid.WATER_VISCOSITY) -> Path:
    """Write a SPlisHSPlasH scene (JSON, with two OBJ meshes) of a closed upright cylinder of
    inner ``radius`` (floor at z = 0, z up) holding about ``pi radius^2 fill`` of water, and
    return the scene file's path.  All paths in it are absolute: SPlisHSPlasH resolves
    relative ones from its interpreter's folder and loads nothing, silently, when that fails.

    The liquid is a volume sampling of a narrower cylinder mesh, off the walls (their volume
    map holds the settled liquid about a spacing off them).  It is made taller so that it
    holds the fill's volume, and settles down; the lattice sampling makes its particle count
    differ from the fill's volume over spacing^3 by a few per cent."""
    import trimesh

    folder = Path(folder).resolve()
    folder.mkdir(parents=True, exist_ok=True)
    offset, inner, column, height = _layout(radius, fill, spacing)
    # The floor and lid are rings of one spacing: a plain cylinder's caps are fans of slivers
    # around one centre vertex, and the volume map near that vertex pushed the liquid up.
    rings = np.linspace(0.0, radius, max(2, int(round(radius / spacing))) + 1)
    profile = np.concatenate([np.stack([rings, np.zeros_like(rings)], axis=1),
                              np.stack([rings[::-1], np.full_like(rings, height)], axis=1)])
    wall = trimesh.creation.revolve(profile, sections=96)
    liquid = trimesh.creation.cylinder(radius=inner, height=column, sections=96)
    liquid.apply_translation([0.0, 0.0, offset + column / 2])
    wall_path, liquid_path = folder / "wall.obj", folder / "liquid.obj"
    wall.export(wall_path)
    liquid.export(liquid_path)
    # The volume map's grid spans the mesh's box grown by 8 support radii (4 r each) on every
    # side; cells of 1.5 spacings resolve the wall's volume over a kernel support.
    margin = 2 * 8 * 4 * particle_radius(spacing)
    cells = [int(math.ceil((size + margin) / (1.5 * spacing)))
             for size in (2 * radius, 2 * radius, height)]
    scene = {
        "Configuration": {
            "particleRadius": particle_radius(spacing), "timeStepSize": dt, "cflMethod": 0,
            "simulationMethod": 4,  # DFSPH
            "gravitation": [0.0, 0.0, -validation.GRAVITY],
            # Since 2.16 a solver's settings are read from the block named after it only; the
            # same keys at the top level are ignored without a word.
            "DFSPH": {"maxIterations": 100, "maxError": 0.01,  # per cent
                      "maxIterationsV": 100, "maxErrorV": 0.1, "enableDivergenceSolver": True},
            "boundaryHandlingMethod": 2,  # volume maps (Bender et al. 2019)
            "kernel": 0, "gradKernel": 0,  # cubic spline
            # Keep particle indices fixed, so a saved state restores particle by particle.
            "enableZSort": False,
            # Without a GUI the simulator refuses to run unless stopAt > 0.
            "stopAt": dt / 2, "pause": False,
            "enablePartioExport": False, "enableVTKExport": False,
            "enableRigidBodyExport": False, "enableStateExport": False,
        },
        "Materials": [{"id": "Fluid", "density0": 1000.0,
                       # Read from its method's block too: a top-level "viscosity" is ignored
                       # and the default, 0.01 m^2/s, is 10^4 times water's.  No viscosity
                       # at the walls (free slip), as fluid.validation's theory assumes.
                       "viscosityMethod": 1,
                       "Standard viscosity": {"viscosity": viscosity, "viscosityBoundary": 0.0},
                       # No emitter: its spare particles wait at the origin, on the floor.
                       "maxEmitterParticles": 0}],
        "RigidBodies": [{
            "geometryFile": str(wall_path), "translation": [0.0, 0.0, 0.0],
            "rotationAxis": [1.0, 0.0, 0.0], "rotationAngle": 0.0, "scale": [1.0, 1.0, 1.0],
            "isDynamic": False, "isWall": False,
            "mapInvert": True,  # the liquid is inside the mesh
            "mapThickness": 0.0, "mapResolution": cells,
        }],
        "FluidModels": [{
            "particleFile": str(liquid_path), "translation": [0.0, 0.0, 0.0],
            "rotationAxis": [1.0, 0.0, 0.0], "rotationAngle": 0.0, "scale": [1.0, 1.0, 1.0],
            "mode": 0,  # regular lattice
            "resolutionSDF": [20, 20, 20],
        }],
    }
    path = folder / "scene.json"
    path.write_text(json.dumps(scene, indent=1))
    return path


# ------------------------------------------------------------------ the cup's frame
class Backend(Protocol):
    """A liquid in a fixed cup: cup-frame positions and velocities, advanced in time."""

    def state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]: ...
    def set_state(self, positions: NDArray, velocities: NDArray) -> None: ...
    def advance(self, seconds: float) -> None: ...


class CupFrameLiquid:
    """A liquid simulated in its cup's frame (``backend``: fixed walls), shown through the host
    API of ``fluid``'s solvers that ``fluid.validation`` uses: ``step(cup_poses, dt)``,
    ``positions()`` in the world frame, ``state_dict()``, ``num_active()``, ...

    The cup translates (no rotation) linearly between the poses of successive steps, as our
    solvers take it; in its frame that is the liquid's velocity changing by minus the cup's
    velocity change at each step, and gravity as it is."""

    def __init__(self, backend: Backend, spacing: float, radius: float, height: float) -> None:
        self.backend, self.spacing = backend, spacing
        self.radius, self.height = radius, height
        self.cup = np.zeros(3)  # cup position (world)
        self.cup_velocity = np.zeros(3)

    def step(self, cup_poses: NDArray, dt: float) -> None:
        pose = np.asarray(cup_poses, dtype=np.float64).reshape(-1)
        if not np.allclose(pose[3:7], [1.0, 0.0, 0.0, 0.0], atol=1e-9):
            raise ValueError("the reference's cup only translates (its walls are fixed)")
        velocity = (pose[:3] - self.cup) / dt
        change = velocity - self.cup_velocity
        if np.any(change):
            x, v = self.backend.state()
            self.backend.set_state(x, v - change)
        self.backend.advance(dt)
        self.cup, self.cup_velocity = pose[:3].copy(), velocity

    def positions(self) -> NDArray[np.float64]:
        return (self.backend.state()[0] + self.cup)[None]

    def num_active(self) -> NDArray[np.int64]:
        return np.array([len(self.backend.state()[0])])

    def spilled_fraction(self) -> NDArray[np.float64]:
        """Fraction of particles out of the cylinder by more than a spacing (the mesh is
        closed, so only a solver that blew up gets any)."""
        x = self.backend.state()[0]
        out = ((np.hypot(x[:, 0], x[:, 1]) > self.radius + self.spacing)
               | (x[:, 2] < -self.spacing) | (x[:, 2] > self.height + self.spacing)
               | ~np.isfinite(x).all(axis=1))
        return np.array([float(out.mean())])

    def particle_volumes(self) -> NDArray[np.float64]:
        """Each particle's rest volume, ``spacing^3`` (the reference is incompressible to
        0.01 %)."""
        return np.full((1, len(self.backend.state()[0])), self.spacing**3)

    def cup_wrench(self) -> NDArray[np.float64]:
        return np.full((1, 6), np.nan)  # not measured in the reference

    def state_dict(self) -> dict[str, NDArray]:
        x, v = self.backend.state()
        return {"positions": x.copy(), "velocities": v.copy(), "cup": self.cup.copy(),
                "cup_velocity": self.cup_velocity.copy()}

    def load_state_dict(self, state: dict[str, NDArray]) -> None:
        self.backend.set_state(state["positions"], state["velocities"])
        self.cup, self.cup_velocity = state["cup"].copy(), state["cup_velocity"].copy()


class SplashBackend:
    """SPlisHSPlasH stepped from Python: one fluid model, static boundaries."""

    def __init__(self, scene: Path, output: Path) -> None:
        import pysplishsplash as sph

        self.sph = sph
        self.base = sph.Exec.SimulatorBase()
        self.base.init(sceneFile=str(scene), useGui=False, outputDir=str(output))
        self.base.initSimulation()
        self.simulation = sph.Simulation.getCurrent()
        self.model = self.simulation.getFluidModel(0)
        self.count = int(self.model.numActiveParticles())
        if self.count == 0:
            raise RuntimeError(f"SPlisHSPlasH loaded no fluid particles from {scene}")
        check_settings(self.settings(), json.loads(Path(scene).read_text()))
        # runSimulation builds the boundary simulator (the volume maps) and steps until the
        # time passes stopAt (one step).  timeStepNoGUI takes one step per call, and none once
        # the time is past stopAt, so stopAt goes out of the way for the driver's steps.
        self.base.runSimulation()
        self.base.setValueFloat(self.base.STOP_AT, STOP_AT_NEVER)
        self.time = self.sph.TimeManager.getCurrent()
        self.dt = float(self.time.getTimeStepSize())

    def settings(self) -> dict[str, float | str]:
        """The loaded scene's solver settings, as the simulator holds them."""
        step, viscosity = self.simulation.getTimeStep(), self.model.getViscosityBase()
        return {"method": type(step).__name__, "viscosity_method": type(viscosity).__name__,
                "particle_volume": float(self.model.getVolume(0)),
                **{key: float(step.getValueFloat(getattr(type(step), name)))
                   for key, name in DFSPH_SETTINGS.items()},
                **{key: float(viscosity.getValueFloat(getattr(type(viscosity), name)))
                   for key, name in VISCOSITY_SETTINGS.items()}}

    def _field(self, name: str) -> NDArray[np.float64]:
        return np.asarray(self.model.getFieldBuffer(name))[: self.count]

    def state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self._field("position").copy(), self._field("velocity").copy()

    def set_state(self, positions: NDArray, velocities: NDArray) -> None:
        for i in range(self.count):
            self.model.setPosition(i, positions[i])
            self.model.setVelocity(i, velocities[i])

    def advance(self, seconds: float) -> None:
        for _ in range(max(1, int(round(seconds / self.dt)))):
            if not self.base.timeStepNoGUI():
                raise RuntimeError("SPlisHSPlasH took no step: its time is past stopAt")


def check_settings(held: dict[str, Any], scene: dict[str, Any]) -> None:
    """Raise unless the simulator holds the scene's DFSPH and viscosity settings and the
    particle volume that ``particle_radius`` assumes: a key it does not know, or one in the
    wrong block, leaves its default in place silently."""
    solver = scene["Configuration"]["DFSPH"]
    material = scene["Materials"][0]["Standard viscosity"]
    radius = scene["Configuration"]["particleRadius"]
    wanted = {"method": "TimeStepDFSPH", "viscosity_method": "Viscosity_Standard",
              "particle_volume": (2 * radius) ** 3,
              **{key: float(solver[key]) for key in DFSPH_SETTINGS},
              **{key: float(material[key]) for key in VISCOSITY_SETTINGS}}

    def same(held: Any, value: str | float) -> bool:  # its floats are single precision
        if isinstance(value, str):
            return held == value
        return isinstance(held, float) and math.isclose(held, value, rel_tol=1e-6,
                                                        abs_tol=1e-12)

    wrong = {key: (held.get(key), value) for key, value in wanted.items()
             if not same(held.get(key), value)}
    if wrong:
        raise RuntimeError("SPlisHSPlasH did not take the scene's settings (held, scene): "
                           + ", ".join(f"{key} {pair}" for key, pair in wrong.items()))


def settle_reference(sim: CupFrameLiquid, seconds: float, dt: float) -> None:
    """Let the sampled column drop and come to rest: velocities zeroed every 50 ms over the
    first 70 % of ``seconds``, then free."""
    steps = int(round(seconds / dt))
    every = max(1, int(round(0.05 / dt)))
    for k in range(steps):
        sim.backend.advance(dt)
        if k < 0.7 * steps and k % every == every - 1:
            x, v = sim.backend.state()
            sim.backend.set_state(x, np.zeros_like(v))


# ------------------------------------------------------------------ measurements
@dataclass
class Row:
    cylinder: str
    solver: str
    particles: int
    frequency_hz: float
    theory_hz: float
    damping_ratio: float
    clean: bool
    spilled_fraction: float
    tilt_deg: float
    theory_tilt_deg: float
    wall_per_sim_s: float


def measure(sim: Any, cylinder: Cylinder, solver: str, args: Args, dt: float) -> Row:
    """Free decay and steady tilt of a settled liquid (``fluid.validation``), timed."""
    start = time.perf_counter()
    decay = validation.free_decay(sim, cylinder.radius, args.amplitude, args.seconds, dt)
    simulated = int((0.1 + args.seconds) / dt) * dt  # free_decay's 0.1 s move, then the decay
    tilt = math.nan
    if args.tilt:
        tilt = validation.steady_tilt(sim, cylinder.radius, args.acceleration, dt)[0]
        simulated += int(1.5 / dt) * dt
    wall = time.perf_counter() - start
    return Row(cylinder.label, solver, int(sim.num_active()[0]), decay.frequency_hz,
               decay.theory_hz, decay.damping_ratio, bool(decay.clean), decay.spilled_fraction,
               tilt, validation.surface_tilt_deg(args.acceleration), wall / simulated)


def ours(cylinder: Cylinder, scheme: str, args: Args) -> Row:
    from fluid_fidelity import DT, _settled
    from fluid_fidelity import Args as FidelityArgs

    fidelity = FidelityArgs(radius=cylinder.radius, fill=cylinder.fill, spacing=args.spacing,
                            acceleration=args.acceleration, decay_seconds=args.seconds,
                            amplitude=args.amplitude, settle_seconds=args.settle_seconds)
    sim = _settled(fidelity, {"scheme": scheme})
    return measure(sim, cylinder, scheme, args, DT)


def reference_environment(threads: int = 1) -> dict[str, str]:
    """The environment of a subprocess that imports pysplishsplash and this repository."""
    env = dict(os.environ, OMP_NUM_THREADS=str(threads),
               PYTHONPATH=os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                           os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    if Path(GL_DISPATCH).exists():
        env["LD_PRELOAD"] = " ".join(filter(None, [GL_DISPATCH, env.get("LD_PRELOAD")]))
    return env


def reference_rows(args: Args, workdir: Path) -> list[Row]:
    """The reference's rows, one subprocess (``WORKER``) per cylinder: a second scene in one
    process fails (SPlisHSPlasH keeps its simulation in process-wide singletons)."""
    env = reference_environment(args.threads)
    python = args.reference_python or sys.executable
    rows = []
    for index, text in enumerate(args.cylinders):
        job, result = workdir / f"job{index}.json", workdir / f"rows{index}.json"
        job.write_text(json.dumps(dict(asdict(args), cylinders=[text])))
        done = subprocess.run([python, str(Path(__file__).resolve()), WORKER, str(job),
                               str(result)], env=env, capture_output=True, text=True)
        if done.returncode != 0 or not result.exists():
            tail = "\n".join((done.stdout + done.stderr).splitlines()[-15:])
            raise RuntimeError(f"the reference failed (exit {done.returncode}); is "
                               f"pysplishsplash=={REFERENCE_VERSION} installed for {python}?"
                               f"\n{tail}")
        rows += [Row(**row) for row in json.loads(result.read_text())]
        print(f"reference {rows[-1]}", flush=True)
    return rows


def _worker(job: str, result: str) -> None:
    from fluid_fidelity import DT

    data = json.loads(Path(job).read_text())
    args = Args(**data)
    workdir = Path(job).parent
    rows = []
    for text in args.cylinders:
        cylinder = Cylinder.parse(text)
        folder = workdir / f"r{cylinder.radius:g}_h{cylinder.fill:g}"
        scene = write_scene(folder, cylinder.radius, cylinder.fill, args.spacing)
        backend = SplashBackend(scene, folder / "output")
        sim = CupFrameLiquid(backend, args.spacing, cylinder.radius,
                             cylinder_height(cylinder.radius, cylinder.fill, args.spacing))
        settle_reference(sim, args.reference_settle_seconds, DT)
        rows.append(measure(sim, cylinder, f"SPlisHSPlasH {REFERENCE_VERSION} DFSPH", args, DT))
    Path(result).write_text(json.dumps([asdict(row) for row in rows]))


def main(args: Args) -> None:
    from fluid_fidelity import DECAY_HEADER, decay_columns

    cylinders = [Cylinder.parse(text) for text in args.cylinders]
    for scheme in args.schemes:
        fluid.config_class(scheme)  # an unknown scheme fails here, before the long runs
    with tempfile.TemporaryDirectory(prefix="fmb-reference-sph-") as temporary:
        workdir = Path(args.workdir or temporary)
        workdir.mkdir(parents=True, exist_ok=True)
        rows = reference_rows(args, workdir) if args.reference else []
    for cylinder in cylinders:
        for scheme in args.schemes:
            rows.append(ours(cylinder, scheme, args))
            print(f"{scheme} {cylinder.label}: {rows[-1]}", flush=True)
    order = {c.label: i for i, c in enumerate(cylinders)}
    rows.sort(key=lambda row: order[row.cylinder])  # stable: the reference first per cylinder
    print(f"\nspacing {args.spacing * 1000:.1f} mm, decay {args.seconds:g} s after a "
          f"{args.amplitude * 1000:g} mm move, a = {args.acceleration:g} m/s^2; wall time of "
          f"the decay and tilt runs over the liquid time they simulate")
    print(f"{'cylinder':>18} {'solver':>26} {'particles':>9} {DECAY_HEADER} "
          f"{'tilt (deg)':>10} {'theory':>7} {'wall s/s':>8}")
    for row in rows:
        print(f"{row.cylinder:>18} {row.solver:>26} {row.particles:>9} {decay_columns(row)} "
              f"{row.tilt_deg:>10.2f} {row.theory_tilt_deg:>7.2f} {row.wall_per_sim_s:>8.2f}")
    print(json.dumps({"spacing": args.spacing, "rows": [asdict(row) for row in rows]}))


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == WORKER:
        _worker(sys.argv[2], sys.argv[3])
    else:
        cli.run(main, Args)
