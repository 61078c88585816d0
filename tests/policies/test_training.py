from __future__ import annotations

import json

import gymnasium as gym
import pytest
import torch
from lowlevel_tiny import CAMERA_SIZE, OBS, dp_config, ldp_config, vae_config

import fmb_tasks  # noqa: F401
from policies.data.dataset import ChunkDataset, action_chunks, load_episodes
from policies.dp.modeling_dp import DiffusionPolicy
from policies.ldp.modeling_ldp import LatentDiffusionPolicy
from policies.registry import make_policy
from policies.training.checkpoint import build_model, config_dict, read_checkpoint, save_checkpoint
from policies.training.training import RunConfig
from policies.vae.training import train_vae


@pytest.fixture(scope="module")
def episodes(demo_file):
    return load_episodes(demo_file, action_offset=3, cameras=OBS.cameras,
                         input_size=OBS.input_size, use_depth=True)


def test_dataset_reads_keyframes_and_histories(demo_file, episodes):
    ep = episodes[0]
    meta = json.loads(demo_file.with_suffix(".json").read_text())["episodes"][0]
    grasp = meta["fmb"]["keyframes"][0]
    assert ep.actions.shape == (meta["elapsed_steps"], 10)
    assert ep.images["front_camera"].shape == (ep.length + 1, 4, 32, 32)
    # Goal: the grasp pose before the grasp step, the place pose from it on.
    assert torch.allclose(ep.goal[grasp["step"] - 1, :3], torch.tensor(grasp["tcp_pose"][:3]))
    assert not torch.allclose(ep.goal[grasp["step"], :3], torch.tensor(grasp["tcp_pose"][:3]))
    # Gripper width: open until the grasp command, closed after it.
    assert ep.actions[grasp["step"] - 1, 9] == pytest.approx(0.08)
    assert ep.actions[grasp["step"], 9] == pytest.approx(0.0)
    item = ChunkDataset(episodes, 32, 2, 4)[0]
    assert item["actions"].shape == (32, 10) and item["proprio"].shape == (4, 19)
    assert item["image.hand_camera"].shape == (2, 4, 32, 32)
    torch.testing.assert_close(item["proprio"][0], item["proprio"][-1])  # padded at t = 0


def test_loader_rejects_demos_without_keyframes(demo_file, tmp_path):
    (tmp_path / "d.h5").symlink_to(demo_file)
    meta = json.loads(demo_file.with_suffix(".json").read_text())
    del meta["episodes"][0]["fmb"]
    (tmp_path / "d.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="keyframes"):
        load_episodes(tmp_path / "d.h5")


def test_vae_training_loop_reduces_loss_checkpoints_and_resumes(scripted_demo, tmp_path):
    cfg = vae_config()
    run = RunConfig(out=tmp_path / "vae", max_steps=40)
    result = train_vae(cfg, [scripted_demo], run)
    losses = result["losses"]
    assert len(losses) == 40 and sum(losses[-5:]) < 0.5 * sum(losses[:5])
    assert result["reconstruction"]["pos_mean_mm"] > 0
    ckpt = read_checkpoint(tmp_path / "vae" / "last.pt")
    assert ckpt["policy_type"] == "vae" and ckpt["step"] == 40
    resumed = train_vae(cfg, [scripted_demo], RunConfig(out=tmp_path / "vae", max_steps=45,
                                                    resume=True))
    assert resumed["steps"] == 45 and len(resumed["losses"]) == 5


@pytest.mark.parametrize("kind", ["ldp", "dp"])
def test_few_training_steps_reduce_the_loss_on_a_real_demo(kind, episodes):
    torch.manual_seed(0)
    model = (LatentDiffusionPolicy(ldp_config(), vae_config()) if kind == "ldp"
             else DiffusionPolicy(dp_config()))
    if kind == "ldp":  # an untrained VAE stands in for a trained one here
        model.vae.action_norm.fit(action_chunks(episodes, 32))
    model.fit(episodes)
    data = ChunkDataset(episodes, model.horizon, OBS.n_obs_steps, OBS.proprio_history)
    # Every 4th step of the short demo: 22 samples (seed 0: ldp 0.86, dp 0.77 of the loss).
    batch = torch.utils.data.default_collate([data[i] for i in range(0, len(data), 4)][:32])

    def loss() -> float:
        return model.compute_loss(batch, generator=torch.Generator().manual_seed(0))["loss"]

    with torch.no_grad():
        before = loss().item()
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3)
    for _ in range(40):
        value = model.compute_loss(batch)["loss"]
        opt.zero_grad()
        value.backward()
        opt.step()
    with torch.no_grad():
        assert loss().item() < 0.9 * before


def test_checkpoint_runs_through_make_policy_in_the_env(episodes, tmp_path):
    model = LatentDiffusionPolicy(ldp_config(), vae_config())
    model.vae.action_norm.fit(action_chunks(episodes, 32))
    model.fit(episodes)
    path = tmp_path / "ldp.pt"
    save_checkpoint(path, model, "ldp", config_dict(policy=model.cfg, vae=model.vae_cfg))
    save_checkpoint(tmp_path / "vae.pt", model.vae, "vae", config_dict(vae=model.vae_cfg))
    with pytest.raises(ValueError, match="'ldp', 'dp'"):
        make_policy(str(tmp_path / "vae.pt"))
    with pytest.raises(ValueError, match="unknown execution overrides.*ensemble_coefficient"):
        make_policy(str(path), ensemble_coef=0.1)  # a misspelt option names the valid ones
    policy = make_policy(str(path), goal="scripted", latency_s=0.06)
    assert policy.control_mode == "pd_ee_pose"
    env = gym.make("FMB-CupTransport-v1", split="in_domain", obs_mode="rgbd",
                   control_mode=policy.control_mode, fluid=False,
                   sensor_configs={"width": CAMERA_SIZE, "height": CAMERA_SIZE})
    try:
        obs, _ = env.reset(seed=0, options={"config_index": 0})
        policy.reset(env)
        for step in range(4):
            action = policy.act(obs, step)
            assert action.shape == (1, 7) and torch.isfinite(action).all()
            obs, *_ = env.step(action)
        assert policy.executor.dropped[1:] == [1] * (len(policy.executor.dropped) - 1)
        with pytest.raises(ValueError, match="rgbd"):
            policy.act({"agent": {}}, 4)
    finally:
        env.close()
    assert build_model(read_checkpoint(path)).latent_scale > 0


def test_goal_frame_model_trains_in_the_goal_frame_and_acts_in_the_world(episodes):
    """A goal-frame LDP learns chunks relative to the goal and returns world-frame actions: the
    training targets it encodes are the dataset's world chunks moved into the goal frame, and a
    chunk it predicts for a goal moved by 10 cm lands near the moved goal, not the old one."""
    from dataclasses import replace

    from policies.data.action_repr import to_goal_frame

    torch.manual_seed(0)
    vae_cfg = vae_config(action_frame="goal")
    model = LatentDiffusionPolicy(ldp_config(), vae_cfg)
    goal_chunks = action_chunks(episodes, 32, "goal")
    world_chunks = action_chunks(episodes, 32)
    goals = torch.cat([ep.goal[: ep.length] for ep in episodes])
    torch.testing.assert_close(goal_chunks, to_goal_frame(world_chunks, goals))
    # The first grasp-phase chunks end at the grasp pose: near the goal frame's origin.
    assert goal_chunks[0, -1, :3].norm() < world_chunks[0, -1, :3].norm()
    model.vae.action_norm.fit(goal_chunks)
    model.fit(episodes)
    data = ChunkDataset(episodes, model.horizon, OBS.n_obs_steps, OBS.proprio_history)
    batch = torch.utils.data.default_collate([data[0]])
    moved = dict(batch, goal=batch["goal"].clone())
    moved["goal"][:, :3] += torch.tensor([0.1, 0.0, 0.0])
    gen = torch.Generator().manual_seed(0)
    chunk = model.predict_chunk(batch, generator=gen)
    chunk_moved = model.predict_chunk(moved, generator=torch.Generator().manual_seed(0))
    assert chunk.shape == (1, 32, 10)
    # Same latent noise, goal moved: the decoded chunk is carried along (up to what the
    # untrained network makes of the changed conditioning).
    shift = (chunk_moved[..., :3] - chunk[..., :3]).mean(dim=1)
    assert 0.05 < shift[0, 0] < 0.15
    with pytest.raises(ValueError, match="goal_source 'keyframe'"):
        LatentDiffusionPolicy(replace(ldp_config(), obs=replace(OBS, goal_source="instruction")),
                              vae_cfg)
