from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch
from lowlevel_tiny import dp_config, ldp_config, vae_config

from policies.data.action_repr import POS, ROT, matrix_to_rot6d
from policies.data.dataset import GOAL_DIM, PROPRIO_DIM
from policies.dp.modeling_dp import DiffusionPolicy
from policies.ldp.modeling_ldp import LatentDiffusionPolicy
from policies.training.checkpoint import (
    build_model,
    config_dict,
    load_file,
    read_checkpoint,
    save_checkpoint,
)
from policies.vae.modeling_vae import ActionVAE, reconstruction_errors


def smooth_chunks(n: int, horizon: int = 32, seed: int = 0) -> torch.Tensor:
    """Smooth TCP paths (m) with slowly turning yaw and a gripper that switches once."""
    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 1, horizon)[None, :, None]
    start = torch.rand(n, 1, 3, generator=g) * 0.4
    vel = (torch.rand(n, 1, 3, generator=g) - 0.5) * 0.3
    pos = start + vel * t + 0.02 * torch.sin(3 * t + torch.rand(n, 1, 3, generator=g))
    yaw = (torch.rand(n, 1, generator=g) - 0.5) + 0.5 * t[..., 0]
    c, s, z, o = torch.cos(yaw), torch.sin(yaw), torch.zeros_like(yaw), torch.ones_like(yaw)
    rot = torch.stack([torch.stack([c, -s, z], -1), torch.stack([s, c, z], -1),
                       torch.stack([z, z, o], -1)], -2)
    switch = torch.randint(0, horizon, (n, 1), generator=g)
    grip = torch.where(torch.arange(horizon)[None] < switch, 0.08, 0.0)
    return torch.cat([pos, matrix_to_rot6d(rot), grip[..., None]], dim=-1)


def fake_batch(model, batch: int = 3) -> dict[str, torch.Tensor]:
    cfg = model.obs_cfg
    g = torch.Generator().manual_seed(1)
    out = {f"image.{cam}": torch.rand(batch, cfg.n_obs_steps, 4, cfg.input_size,
                                      cfg.input_size, generator=g) for cam in cfg.cameras}
    out["proprio"] = torch.randn(batch, cfg.proprio_history, PROPRIO_DIM, generator=g)
    out["goal"] = torch.randn(batch, GOAL_DIM, generator=g)
    out["actions"] = smooth_chunks(batch, model.horizon)
    return out


def fitted(model):
    b = fake_batch(model, 16)
    model.obs_encoder.fit(b["proprio"], b["goal"])
    if hasattr(model, "vae"):  # an untrained VAE stands in for a trained one here
        model.vae.action_norm.fit(smooth_chunks(64, model.horizon))
    model.fit_target_stats(smooth_chunks(64, model.horizon))
    return model


def test_vae_shapes_and_round_trip_after_short_fit():
    torch.manual_seed(0)
    vae = ActionVAE(vae_config(kl_weight=1e-6))
    train = smooth_chunks(512)
    held_out = smooth_chunks(64, seed=1)
    vae.action_norm.fit(train)
    mean, logvar = vae.encode(vae.action_norm.normalize(held_out))
    assert mean.shape == logvar.shape == (64, 8, 8)
    assert vae.decode(mean).shape == (64, 32, 10)
    before = reconstruction_errors(vae, held_out)
    opt = torch.optim.AdamW(vae.parameters(), lr=2e-3)
    for _ in range(200):
        batch = train[torch.randint(0, 512, (64,))]
        loss = vae.compute_loss(batch)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = reconstruction_errors(vae, held_out)
    assert after["pos_mean_mm"] < 0.5 * before["pos_mean_mm"]
    assert after["rot_mean_deg"] < 0.5 * before["rot_mean_deg"], after


@pytest.mark.parametrize("kind", ["ldp", "dp"])
def test_policy_shapes_end_to_end(kind):
    model = (LatentDiffusionPolicy(ldp_config(), vae_config()) if kind == "ldp"
             else DiffusionPolicy(dp_config()))
    fitted(model)
    batch = fake_batch(model)
    loss = model.compute_loss(batch)["loss"]
    assert loss.ndim == 0 and math.isfinite(loss.item())
    loss.backward()
    chunk = model.predict_chunk(batch)
    assert chunk.shape == (3, 32, 10) and torch.isfinite(chunk).all()
    if kind == "ldp":
        assert model.target_shape == (8, 8)
        assert all(p.grad is None for p in model.vae.parameters()), "the VAE stays frozen"


def test_a_camera_free_policy_conditions_on_proprioception_and_goal_only():
    from dataclasses import replace

    cfg = ldp_config()
    obs = replace(cfg.obs, cameras=(), goal_delta=True)
    model = fitted(LatentDiffusionPolicy(replace(cfg, obs=obs), vae_config()))
    assert model.obs_encoder.goal_delta_norm is not None
    assert not list(model.obs_encoder.vision)
    batch = fake_batch(model)
    assert not any(k.startswith("image.") for k in batch)
    assert math.isfinite(model.compute_loss(batch)["loss"].item())
    g = torch.Generator().manual_seed(3)
    chunk = model.eval().predict_chunk(batch, generator=g)
    assert chunk.shape == (3, 32, 10)
    # The goal reaches the output: another goal, the same noise, another chunk.
    other = {**batch, "goal": batch["goal"] + 1.0}
    moved = model.predict_chunk(other, generator=torch.Generator().manual_seed(3))
    assert (moved - chunk).abs().max() > 1e-4


def fitted_with_config(kind: str):
    """A fitted tiny LDP or DP and the config dict its checkpoint stores."""
    if kind == "ldp":
        model = fitted(LatentDiffusionPolicy(ldp_config(), vae_config()))
        return model, config_dict(policy=model.cfg, vae=model.vae_cfg)
    model = fitted(DiffusionPolicy(dp_config()))
    return model, config_dict(policy=model.cfg)


@pytest.mark.parametrize("kind", ["ldp", "dp"])
def test_checkpoint_round_trip_gives_identical_actions(kind, tmp_path):
    model, config = fitted_with_config(kind)
    save_checkpoint(tmp_path / "m.pt", model, kind, config)
    loaded = build_model(read_checkpoint(tmp_path / "m.pt"))  # the loader that runs no code
    batch = fake_batch(model)
    a = model.eval().predict_chunk(batch, generator=torch.Generator().manual_seed(3))
    b = loaded.predict_chunk(batch, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.parametrize("junk", [b"abc", b"\x80\x02", b"PK\x03\x04 torn zip"])
def test_a_junk_checkpoint_is_one_corrupt_or_truncated_error(junk, tmp_path):
    path = tmp_path / "junk.pt"
    path.write_bytes(junk)
    with pytest.raises(ValueError, match="is corrupt or truncated"):
        load_file(path)


@pytest.mark.parametrize("kind", ["ldp", "dp"])
def test_a_checkpoint_saved_with_image_size_loads_it_as_input_size(kind, tmp_path):
    # Checkpoints made before the rename name the network's image input image_size.
    model, config = fitted_with_config(kind)
    obs = config["policy"]["obs"]
    obs["image_size"] = obs.pop("input_size")
    save_checkpoint(tmp_path / "m.pt", model, kind, config)
    loaded = build_model(read_checkpoint(tmp_path / "m.pt"))
    assert loaded.obs_cfg == model.obs_cfg and loaded.obs_cfg.input_size == 32  # not 128
    batch = fake_batch(model)
    a = model.eval().predict_chunk(batch, generator=torch.Generator().manual_seed(3))
    b = loaded.predict_chunk(batch, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_bad_configs_name_the_choices():
    with pytest.raises(ValueError, match="divisible|latent_len"):
        ActionVAE(vae_config(horizon=30))
    bad = replace(ldp_config(), obs=replace(ldp_config().obs, input_size=0))
    with pytest.raises(ValueError, match=r"^input_size must be >= 1, got 0$"):
        LatentDiffusionPolicy(bad, vae_config())


def test_smooth_chunk_helper_is_valid():
    chunk = smooth_chunks(2)
    assert chunk[..., POS].abs().max() < 1.0
    assert torch.allclose(chunk[..., ROT][..., :3].norm(dim=-1), torch.ones(2, 32))
