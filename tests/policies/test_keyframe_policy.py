"""Keyframe policy on a tiny real demo: fusion against the renderer, demo reading (recorded
rgbd obs and re-rendered env states agree), training, checkpoints, inference shapes.

The demo is the session's scripted episode recorded with state observations (conftest.py; a
full rgbd recording takes about a minute on CPU); its keyframe frames are re-rendered from the
env states, which the tests show to match an rgbd recording."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import h5py
import numpy as np
import pytest
import torch

from policies.keyframe.configuration_keyframe import get_config
from policies.keyframe.dataset import (
    GRIPPER_CLOSED,
    GRIPPER_OPEN,
    PHASE_AFTER_GRASP,
    PHASE_BEFORE_GRASP,
    StateReplayRenderer,
    _read_h5_obs,
    collate,
    load_demo_samples,
    load_samples,
)
from policies.keyframe.inference import KeyframePredictor
from policies.keyframe.modeling_keyframe import KeyframePolicy, load_checkpoint
from policies.keyframe.pointcloud import fuse_cameras
from policies.keyframe.training import format_metrics, train

SPLIT, CONFIG_INDEX, SEED = "train", 0, 0
NAME = f"{SPLIT}_cfg{CONFIG_INDEX:02d}_seed{SEED}"

# The cpu preset shrunk further so that a training step takes a few tens of ms.
TINY = get_config("cpu").replace(view_size=16, patch_size=4, dim=32, heads=2,
                                 layers_per_view=1, layers_joint=1, decoder_channels=8,
                                 head_hidden=32, batch_size=4, lr=3e-3, warmup_steps=1,
                                 grasp_sample_steps=(0, 3), place_sample_offsets=(2, 6))


@pytest.fixture(scope="module")
def renderer():
    # Also render the renderer's position buffer: the fusion test's ground truth.
    r = StateReplayRenderer(obs_mode="rgb+depth+position")
    yield r
    r.close()


@pytest.fixture(scope="module")
def demo_dir(scripted_demo) -> Path:
    """One scripted episode (state observations) with FMB keyframe annotations in its json."""
    assert scripted_demo.name == f"{NAME}.h5"
    return scripted_demo.parent


@pytest.fixture(scope="module")
def samples(demo_dir, renderer):
    return load_demo_samples(demo_dir / f"{NAME}.h5", TINY, renderer)


def test_fusion_matches_the_renderers_position_buffer(demo_dir, renderer):
    # The renderer's own per-pixel camera-frame positions are the ground truth for where each
    # depth pixel is; fusion must reproduce them from depth + intrinsics + extrinsics.
    meta = json.loads((demo_dir / f"{NAME}.json").read_text())
    with h5py.File(demo_dir / f"{NAME}.h5") as f:
        obs = renderer.render(meta["env_info"], meta["episodes"][0], f["traj_0"], [0])[0]
        cup_world = f["traj_0"]["env_states"]["actors"]["cup"][0, :3]
    config = get_config("cpu")
    batched = {key: {cam: {k: torch.as_tensor(v)[None] for k, v in data.items()}
                     for cam, data in obs[key].items()} for key in ("sensor_data", "sensor_param")}
    cloud = fuse_cameras(batched, config.cameras, config.base_pos, config.base_quat)
    truth = []
    for cam in config.cameras:
        pos_gl = torch.as_tensor(obs["sensor_data"][cam]["position"]).reshape(-1, 3) / 1000.0
        cam2world = torch.as_tensor(obs["sensor_param"][cam]["cam2world_gl"])
        truth.append(pos_gl @ cam2world[:3, :3].T + cam2world[:3, 3])
    truth = torch.cat(truth) - torch.tensor(config.base_pos)
    valid = cloud.valid[0]
    assert valid.float().mean() > 0.9
    error = torch.linalg.norm(cloud.points[0, valid] - truth[valid], dim=-1)
    assert error.max() < 2e-3  # depth is quantised to 1 mm
    # And the cup stands where the env state says: fused points around its axis, up its side.
    cup = torch.as_tensor(cup_world) - torch.tensor(config.base_pos)
    near = torch.linalg.norm(cloud.points[0, valid, :2] - cup[:2], dim=-1) < 0.06
    assert near.sum() > 20 and cloud.points[0, valid][near, 2].max() > 0.05


def test_recorded_and_rerendered_observations_agree(tmp_path, renderer):
    from mani_skill.utils.wrappers.record import RecordEpisode

    from policies.scripted import ScriptedTransportPolicy

    env = gym.make("FMB-CupTransport-v1", split=SPLIT, obs_mode="rgbd",
                   control_mode="pd_ee_pose", fluid=False)
    env = RecordEpisode(env, output_dir=str(tmp_path), save_trajectory=True,
                        trajectory_name="short", save_video=False)
    env.reset(seed=SEED, options={"config_index": CONFIG_INDEX})
    script = ScriptedTransportPolicy(control_dt=env.unwrapped.control_dt)
    script.reset(env)
    for step in range(3):
        env.step(script.act(step))
    env.close()
    meta = json.loads((tmp_path / "short.json").read_text())
    with h5py.File(tmp_path / "short.h5") as f:
        recorded = _read_h5_obs(f["traj_0"], [0, 3], TINY.cameras)
        rendered = renderer.render(meta["env_info"], meta["episodes"][0], f["traj_0"], [0, 3])
    for rec, ren in zip(recorded, rendered):
        for cam in TINY.cameras:
            depth_diff = np.abs(rec["sensor_data"][cam]["depth"].astype(int)
                                - ren["sensor_data"][cam]["depth"].astype(int))
            assert depth_diff.max() <= 2
            rgb_diff = np.abs(rec["sensor_data"][cam]["rgb"].astype(int)
                              - ren["sensor_data"][cam]["rgb"].astype(int))
            assert rgb_diff.mean() < 1.0
            np.testing.assert_allclose(rec["sensor_param"][cam]["extrinsic_cv"],
                                       ren["sensor_param"][cam]["extrinsic_cv"], atol=1e-5)
        np.testing.assert_allclose(rec["extra"]["tcp_pose"], ren["extra"]["tcp_pose"],
                                   atol=1e-5)


def test_samples_pair_observations_with_the_next_keyframe(demo_dir, samples):
    meta = json.loads((demo_dir / f"{NAME}.json").read_text())
    grasp, place = meta["episodes"][0]["fmb"]["keyframes"]
    assert [s.meta["step"] for s in samples] == [0, 3, grasp["step"] + 2, grasp["step"] + 6]
    assert [s.phase for s in samples] == [PHASE_BEFORE_GRASP] * 2 + [PHASE_AFTER_GRASP] * 2
    assert [s.gripper for s in samples] == [GRIPPER_CLOSED] * 2 + [GRIPPER_OPEN] * 2
    np.testing.assert_allclose(samples[0].target_pos, grasp["tcp_pose"][:3])
    np.testing.assert_allclose(samples[-1].target_quat, place["tcp_pose"][3:])
    # The grasp keyframe holds the TCP at the cup (a side grasp at about half its height).
    assert samples[0].obs["sensor_data"]["front_camera"]["rgb"].shape == (128, 128, 3)
    assert samples[0].meta["split"] == SPLIT


def test_unannotated_demos_are_rejected(demo_dir, tmp_path):
    for suffix in (".h5", ".json"):
        (tmp_path / f"{NAME}{suffix}").write_bytes((demo_dir / f"{NAME}{suffix}").read_bytes())
    meta = json.loads((tmp_path / f"{NAME}.json").read_text())
    del meta["episodes"][0]["fmb"]["keyframes"][1]
    (tmp_path / f"{NAME}.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"lacks keyframes \['place'\]"):
        load_samples(tmp_path, TINY)
    del meta["episodes"][0]["fmb"]
    (tmp_path / f"{NAME}.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="no keyframe annotation"):
        load_samples(tmp_path, TINY)


@pytest.mark.parametrize("rotation_head", ["rot6d", "bins"])
def test_a_few_training_steps_reduce_the_loss(samples, rotation_head):
    torch.manual_seed(0)
    model = KeyframePolicy(TINY.replace(rotation_head=rotation_head))
    optimizer = torch.optim.AdamW(model.parameters(), lr=3e-3)
    batch = collate(samples)
    losses = []
    for _ in range(8):
        loss = model.compute_loss(batch, augment=False, generator=torch.Generator().manual_seed(0))
        optimizer.zero_grad()
        loss["total"].backward()
        optimizer.step()
        losses.append(float(loss["total"].detach()))
    assert np.mean(losses[-2:]) < 0.95 * np.mean(losses[:2]), losses


def test_checkpoint_round_trip_and_inference_shapes(samples, tmp_path):
    result = train(TINY, samples, epochs=1, seed=0, out_dir=tmp_path, eval_samples=samples)
    assert result.checkpoint is not None and result.checkpoint.exists()
    assert set(result.metrics) == {"all", SPLIT, f"{SPLIT}/grasp", f"{SPLIT}/place"}
    assert result.metrics["all"]["count"] == len(samples)
    # "all" pools the phases: its error is the count-weighted mean of the grasp and place ones.
    parts = [result.metrics[f"{SPLIT}/{phase}"] for phase in ("grasp", "place")]
    pooled = sum(p["translation_cm"] * p["count"] for p in parts) / sum(p["count"] for p in parts)
    assert result.metrics["all"]["translation_cm"] == pytest.approx(pooled, rel=1e-5)
    # Each stage's error is reported: the coarse estimate is the stage-one prediction.
    batch = collate(samples)
    coarse = result.model.eval().predict(batch["obs"], batch["phase"])["coarse_pos"]
    coarse_cm = torch.linalg.norm(coarse - batch["target_pos"], dim=-1) * 100.0
    assert result.metrics["all"]["coarse_translation_cm"] == pytest.approx(
        float(coarse_cm.mean()), rel=1e-4)
    assert "coarse (cm)" in format_metrics(result.metrics)
    expected = result.model.eval().predict(batch["obs"], batch["phase"])
    loaded, checkpoint = load_checkpoint(result.checkpoint)
    assert checkpoint["config"] == TINY.to_dict() and checkpoint["epoch"] == 1
    got = loaded.predict(batch["obs"], batch["phase"])
    for key in ("pos", "quat", "gripper"):
        assert torch.equal(expected[key], got[key]), key

    # The wrapper takes an observation as the env returns it (batched, num_envs = 1).
    predictor = KeyframePredictor.from_checkpoint(result.checkpoint)
    one = collate(samples[:1])["obs"]
    prediction = predictor.predict(one, "before_grasp")
    assert prediction.pos.shape == (1, 3) and prediction.quat.shape == (1, 4)
    assert prediction.gripper_closed.shape == (1,) and prediction.gripper_closed.dtype == torch.bool
    torch.testing.assert_close(torch.linalg.norm(prediction.quat, dim=-1), torch.ones(1))
    assert prediction.pose().shape == (1, 7)
    # Predictions stay inside the workspace box.
    lo = torch.tensor(TINY.workspace_min) + torch.tensor(TINY.base_pos)
    hi = torch.tensor(TINY.workspace_max) + torch.tensor(TINY.base_pos)
    assert ((prediction.pos >= lo) & (prediction.pos <= hi)).all()

    # Resuming continues from the saved epoch with the saved optimiser state.
    resumed = train(TINY, samples, epochs=2, seed=0, out_dir=tmp_path / "resumed",
                    resume=result.checkpoint)
    assert len(resumed.losses) == 1  # one epoch of one batch of 4 samples left
    with pytest.raises(ValueError, match="same config"):
        train(TINY.replace(dim=64, heads=2), samples, epochs=2, resume=result.checkpoint)
