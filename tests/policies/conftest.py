"""Real demos shared by the policy tests, recorded once per session (no liquid, to keep it fast):

* ``scripted_demo``: the whole scripted episode with state observations and env states (a
  few ms a step). The keyframe tests re-render the frames they need from its env states, the
  action tests and the VAE read its recorded TCP path.
* ``demo_file``: the same episode in rgbd with small sensor images, cut a little after the
  grasp. Rendering costs ~0.1 s a frame on CPU whatever the camera size, so the recording
  stops once the grasp and the switch of the goal to the place pose are in it; its place
  keyframe (pose and step) comes from the whole episode, past the cut.

Both carry the demo generator's "fmb" keyframes, added here from the gripper command's sign
changes (the loaders themselves never guess keyframes).
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from lowlevel_tiny import CAMERA_SIZE

SPLIT, CONFIG_INDEX, SEED = "train", 0, 0
STEPS_AFTER_GRASP = 16  # of the rgbd demo: the gripper closes, the goal is the place pose


@contextlib.contextmanager
def torch_threads(n: int):
    threads = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


@pytest.fixture(autouse=True)
def one_torch_thread():
    # On a machine with few cores, torch's extra intra-op threads compete with the renderer's
    # and other jobs' threads: the tiny models' steps run several times faster with one.
    with torch_threads(1):
        yield


@pytest.fixture(scope="session", autouse=True)
def render_context():
    # SAPIEN frees its render context (compiled shaders included) when the last render system
    # goes, so every rgbd env built after the others were closed would pay the ~8 s CPU of a
    # first camera picture again. Holding a render system on the envs' render device for the
    # session keeps it (the device is ManiSkill's default choice, CUDA where there is one).
    import sapien
    from mani_skill.envs.utils.system.backend import parse_sim_and_render_backend
    from mani_skill.render.utils import can_render

    device = parse_sim_and_render_backend("physx_cpu", "gpu").render_device
    system = sapien.render.RenderSystem(device) if can_render(device) else None
    yield system


def keyframe_steps(h5_path: Path) -> tuple[int, int]:
    """Grasp and place steps: the first actions carrying the closing / opening command."""
    with h5py.File(h5_path) as f:
        gripper = np.asarray(f["traj_0"]["actions"][:, -1])
    changes = np.flatnonzero(np.sign(gripper[1:]) != np.sign(gripper[:-1])) + 1
    assert len(changes) == 2 and gripper[changes[0]] < 0 < gripper[changes[1]], changes
    return int(changes[0]), int(changes[1])


def annotate(h5_path: Path, keyframes: list[dict], fmb: dict) -> None:
    meta_path = h5_path.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    meta["episodes"][0]["fmb"] = {"keyframes": keyframes, "judge": "", "screening": {},
                                  "cup": {}, **fmb}
    meta_path.write_text(json.dumps(meta))


@pytest.fixture(scope="session")
def scripted_demo(tmp_path_factory) -> Path:
    """The whole scripted episode (obs_mode state_dict: the TCP pose and qpos are recorded,
    no images), annotated with its grasp and place keyframes."""
    from fmb_tasks.rollout import record_episode
    from policies.scripted import ScriptedPolicy

    out = tmp_path_factory.mktemp("scripted_demo")
    with torch_threads(1):
        result = record_episode(ScriptedPolicy(), SPLIT, CONFIG_INDEX, SEED, out_dir=out,
                                obs_mode="state_dict", video=False,
                                env_kwargs={"fluid": False})
    assert result.success
    path = Path(result.trajectory)
    with h5py.File(path) as f:
        tcp = np.asarray(f["traj_0"]["obs"]["extra"]["tcp_pose"])
    keyframes = [{"name": name, "step": step, "tcp_pose": tcp[step].tolist()}
                 for name, step in zip(("grasp", "place"), keyframe_steps(path))]
    annotate(path, keyframes, {"instruction": result.instruction, "split": SPLIT,
                               "scene": result.scene})
    return path


@pytest.fixture(scope="session")
def demo_file(tmp_path_factory, scripted_demo) -> Path:
    """The scripted episode recorded in rgbd (CAMERA_SIZE px images) up to STEPS_AFTER_GRASP
    steps after the grasp, with the whole episode's keyframes."""
    from fmb_tasks.rollout import record_episode
    from policies.scripted import ScriptedPolicy

    meta = json.loads(scripted_demo.with_suffix(".json").read_text())["episodes"][0]
    keyframes = meta["fmb"]["keyframes"]
    grasp = keyframes[0]["step"]
    out = tmp_path_factory.mktemp("demo")
    with torch_threads(1):
        result = record_episode(
            ScriptedPolicy(), SPLIT, CONFIG_INDEX, SEED, out_dir=out, obs_mode="rgbd",
            video=False,
            env_kwargs={"fluid": False,
                        "sensor_configs": {"width": CAMERA_SIZE, "height": CAMERA_SIZE}},
            max_steps=grasp + STEPS_AFTER_GRASP)
    path = Path(result.trajectory)
    # The same episode as the state recording, cut short: same commands, same TCP path.
    with h5py.File(path) as f, h5py.File(scripted_demo) as full:
        steps = f["traj_0"]["actions"].shape[0]
        assert steps == grasp + STEPS_AFTER_GRASP
        np.testing.assert_array_equal(f["traj_0"]["actions"][:],
                                      full["traj_0"]["actions"][:steps])
        np.testing.assert_allclose(f["traj_0"]["obs"]["extra"]["tcp_pose"][:],
                                   full["traj_0"]["obs"]["extra"]["tcp_pose"][:steps + 1],
                                   atol=1e-5)
    annotate(path, keyframes, {k: meta["fmb"][k] for k in ("instruction", "split", "scene")})
    return path
