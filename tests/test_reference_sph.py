"""The reference benchmark's helpers: the SPlisHSPlasH scene it writes and the cup-frame view of
a liquid.  Neither needs pysplishsplash (the solver itself only runs in the benchmark)."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

trimesh = pytest.importorskip("trimesh")

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "reference_sph.py"
_SPEC = importlib.util.spec_from_file_location("reference_sph", _PATH)
reference_sph = importlib.util.module_from_spec(_SPEC)
sys.modules["reference_sph"] = reference_sph
_SPEC.loader.exec_module(reference_sph)


def test_scene_paths_are_absolute_and_the_liquid_starts_off_the_wall(tmp_path: Path) -> None:
    radius, fill, spacing = 0.035, 0.07, 0.005
    scene_path = reference_sph.write_scene(tmp_path / "scene", radius, fill, spacing)
    scene = json.loads(scene_path.read_text())
    config = scene["Configuration"]
    assert config["stopAt"] > 0  # without a GUI the simulator refuses stopAt <= 0
    assert config["particleRadius"] == pytest.approx(spacing / 2)
    assert config["gravitation"] == [0.0, 0.0, pytest.approx(-9.81)]
    # The solver's and the viscosity's settings only count in the blocks named after them.
    assert config["DFSPH"]["maxError"] == pytest.approx(0.01)
    assert not {"maxError", "maxErrorV", "maxIterations", "viscosity"} & set(config)
    material = scene["Materials"][0]
    assert "viscosity" not in material
    assert material["Standard viscosity"]["viscosity"] == pytest.approx(1e-6)
    wall_file = Path(scene["RigidBodies"][0]["geometryFile"])
    liquid_file = Path(scene["FluidModels"][0]["particleFile"])
    assert wall_file.is_absolute() and liquid_file.is_absolute()
    assert wall_file.exists() and liquid_file.exists()

    wall, liquid = trimesh.load(wall_file), trimesh.load(liquid_file)
    assert wall.is_watertight and wall.volume > 0  # outward normals: mapInvert keeps inside
    height = reference_sph.cylinder_height(radius, fill, spacing)
    assert wall.bounds[0] == pytest.approx([-radius, -radius, 0.0], abs=1e-4)
    assert wall.bounds[1][2] == pytest.approx(height)
    # Centres sit a particle radius inside the liquid's mesh: three radii off wall and floor.
    lo, hi = liquid.bounds
    assert reference_sph.START_OFF_WALL == 3
    assert radius - hi[0] == pytest.approx(spacing, abs=1e-4)
    assert lo[2] == pytest.approx(spacing)
    assert hi[2] < height
    assert liquid.volume == pytest.approx(math.pi * radius**2 * fill, rel=0.01)


def _held(**changes: object) -> dict[str, object]:
    """What SplashBackend.settings() reads from a simulation that took the scene as written."""
    held = {"method": "TimeStepDFSPH", "viscosity_method": "Viscosity_Standard",
            "particle_volume": 1.25e-7, "maxError": 0.009999999776482582,
            "maxErrorV": 0.10000000149011612, "viscosity": 9.999999974752427e-07,
            "viscosityBoundary": 0.0}
    return held | changes


def test_settings_the_simulator_did_not_take_are_refused(tmp_path: Path) -> None:
    scene = json.loads(reference_sph.write_scene(tmp_path, 0.035, 0.07, 0.005).read_text())
    reference_sph.check_settings(_held(), scene)  # single precision is close enough
    # 2.19 with top-level keys: its default standard viscosity, 10^4 times water's.
    with pytest.raises(RuntimeError, match="viscosity"):
        reference_sph.check_settings(_held(viscosity=0.009999999776482582), scene)
    with pytest.raises(RuntimeError, match="particle_volume"):  # 0.8 (2 r)^3, before 2.19
        reference_sph.check_settings(_held(particle_volume=1e-7), scene)
    with pytest.raises(RuntimeError, match="method"):
        reference_sph.check_settings(_held(method="TimeStepWCSPH"), scene)


def test_too_narrow_a_cylinder_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="too small"):
        reference_sph.write_scene(tmp_path, 0.01, 0.05, 0.005)


class _Ballistic:
    """Free particles (no forces): the cup's frame must not move them in the world."""

    def __init__(self, positions: np.ndarray) -> None:
        self.x, self.v = positions.copy(), np.zeros_like(positions)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.x.copy(), self.v.copy()

    def set_state(self, positions: np.ndarray, velocities: np.ndarray) -> None:
        self.x, self.v = np.array(positions), np.array(velocities)

    def advance(self, seconds: float) -> None:
        self.x = self.x + self.v * seconds


def _pose(x: float, y: float = 0.0) -> np.ndarray:
    return np.array([[x, y, 0.0, 1.0, 0.0, 0.0, 0.0]])


def test_cup_frame_keeps_free_particles_still_in_the_world() -> None:
    start = np.random.default_rng(0).uniform([-0.02, -0.02, 0.01], [0.02, 0.02, 0.05], (50, 3))
    sim = reference_sph.CupFrameLiquid(_Ballistic(start), 0.005, 0.2, 0.1)
    dt = 0.005
    saved = sim.state_dict()
    for k in range(1, 40):
        t = k * dt
        sim.step(_pose(0.5 * 2.0 * t**2, 0.01 * math.sin(20 * t)), dt)
        np.testing.assert_allclose(sim.positions()[0], start, atol=1e-12)
    assert sim.positions().shape == (1, 50, 3) and sim.num_active()[0] == 50
    np.testing.assert_allclose(sim.particle_volumes(), np.full((1, 50), 0.005**3))
    # In the cup's frame they drift backwards by the cup's 3.8 cm: still in a 20 cm radius,
    # about half of them out of a 3.5 cm one.
    assert sim.spilled_fraction()[0] == 0.0
    sim.radius = 0.035
    assert sim.spilled_fraction()[0] > 0.3
    sim.load_state_dict(saved)
    np.testing.assert_allclose(sim.positions()[0], start)
    with pytest.raises(ValueError, match="translates"):
        sim.step(np.array([[0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]]), dt)


def test_cylinder_argument() -> None:
    assert reference_sph.Cylinder.parse("0.035:0.07") == reference_sph.Cylinder(0.035, 0.07)
    for bad in ("0.035", "a:b", "0:0.07"):
        with pytest.raises(ValueError, match="RADIUS:FILL|positive"):
            reference_sph.Cylinder.parse(bad)


# Run in a subprocess of an interpreter that has pysplishsplash (FMB_REFERENCE_PYTHON, default
# this one): its bindings need LD_PRELOAD, and a process holds one scene.
_LOADED_SCENE = """
import importlib.util, sys
import numpy as np
spec = importlib.util.spec_from_file_location("reference_sph", sys.argv[1])
ref = importlib.util.module_from_spec(spec)
sys.modules["reference_sph"] = ref
spec.loader.exec_module(ref)
scene = ref.write_scene(sys.argv[2], 0.04, 0.04, 0.01)
backend = ref.SplashBackend(scene, ref.Path(sys.argv[2]) / "output")
start = backend.time.getTime()
backend.advance(0.01)
x, v = backend.state()
print(backend.time.getTime() - start, backend.dt, len(x), np.isfinite(x).all(), x[:, 2].min())
"""


def test_the_reference_takes_the_scene_and_steps_a_host_step_in_its_own_steps(
        tmp_path: Path) -> None:
    python = os.environ.get("FMB_REFERENCE_PYTHON", sys.executable)
    env = reference_sph.reference_environment()
    if subprocess.run([python, "-c", "import pysplishsplash"], env=env,
                      capture_output=True).returncode != 0:
        pytest.skip(f"pysplishsplash is not importable by {python} (FMB_REFERENCE_PYTHON)")
    done = subprocess.run([python, "-c", _LOADED_SCENE, str(_PATH), str(tmp_path)], env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    # SplashBackend raised nothing, so the simulator holds the scene's settings; 10 ms took
    # ten of its 1 ms steps (timeStepNoGUI takes one per call).
    elapsed, dt, count, finite, lowest = done.stdout.split()[-5:]
    assert float(dt) == pytest.approx(0.001)
    assert float(elapsed) == pytest.approx(0.01, abs=1e-6)
    assert int(count) > 100 and finite == "True" and float(lowest) > 0
