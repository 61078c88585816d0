"""The hierarchical policy (keyframe goals behind the LDP/DP low level) and the flat,
instruction-conditioned LDP-only baseline, with tiny untrained checkpoints on the env's
recorded rgbd observations."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
import pytest
import torch
import tyro
from lowlevel_tiny import OBS, dp_config, ldp_config, vae_config

from fmb_tasks.envs.scene_builder import ROBOT_BASE_POSE
from fmb_tasks.language import tokenize
from policies.chunk_policy import ChunkPolicy
from policies.data.action_repr import GRIP, GRIPPER_OPEN_WIDTH, pose_to_9d
from policies.data.dataset import ChunkDataset, action_chunks, load_episodes
from policies.dp.modeling_dp import DiffusionPolicy
from policies.hierarchical import (
    HierarchicalPolicy,
    KeyframeGoalProvider,
    read_hierarchical_spec,
    save_hierarchical_spec,
)
from policies.keyframe.configuration_keyframe import get_config
from policies.keyframe.modeling_keyframe import KeyframePolicy
from policies.ldp.modeling_ldp import LatentDiffusionPolicy
from policies.registry import make_policy
from policies.runtime.executor import ExecutionConfig
from policies.training.checkpoint import config_dict, read_checkpoint, save_checkpoint

# The keyframe cpu preset shrunk to a few ms per prediction (as in test_keyframe_policy).
KEYFRAME_TINY = get_config("cpu").replace(view_size=16, patch_size=4, dim=32, heads=2,
                                          layers_per_view=1, layers_joint=1,
                                          decoder_channels=8, head_hidden=32)
# Synchronous, no ensemble, no latency: the action of a step is the first action of the chunk
# inferred from that step's observation, so a test can dictate the gripper command.
EXECUTION = {"ensemble": False, "latency_s": 0.0}
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    # The CI machine has two loaded cores: a second intra-op thread only adds contention.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def episodes(demo_file):
    return load_episodes(demo_file, action_offset=3, cameras=OBS.cameras,
                         input_size=OBS.input_size, use_depth=True, instructions=True)


def _low_level(kind: str, episodes, goal_source: str = "keyframe"):
    torch.manual_seed(0)
    if kind == "ldp":
        cfg = ldp_config()
        cfg = replace(cfg, obs=replace(cfg.obs, goal_source=goal_source))
        model = LatentDiffusionPolicy(cfg, vae_config())
        model.vae.action_norm.fit(action_chunks(episodes, 32))  # an untrained VAE suffices
    else:
        cfg = dp_config()
        model = DiffusionPolicy(replace(cfg, obs=replace(cfg.obs, goal_source=goal_source)))
    model.fit(episodes)
    return model


def _save_low_level(model, path: Path) -> Path:
    configs = {"policy": model.cfg}
    if model.policy_type == "ldp":
        configs["vae"] = model.vae_cfg
    save_checkpoint(path, model, model.policy_type, config_dict(**configs))
    return path


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory, episodes) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("hier")
    torch.manual_seed(0)
    keyframe = KeyframePolicy(KEYFRAME_TINY)
    save_checkpoint(out / "keyframe.pt", keyframe, "keyframe", keyframe.config.to_dict())
    paths = {"keyframe": out / "keyframe.pt"}
    for kind in ("ldp", "dp"):
        paths[kind] = _save_low_level(_low_level(kind, episodes), out / f"{kind}.pt")
    paths["ldp_only"] = _save_low_level(_low_level("ldp", episodes, "instruction"),
                                        out / "ldp_only.pt")
    paths["spec"] = save_hierarchical_spec(out / "specs" / "hier_ldp.pt", paths["keyframe"],
                                           paths["ldp"], **EXECUTION)
    return paths


class RecordedEpisode:
    """The demo's recorded observations (rgbd, no liquid, small sensors: exactly what the env
    gave the scripted policy), replayed step by step, and a stand-in for the env where the
    policies read it at reset (env count, control period, robot root pose, episode seed).
    A live env would cost 15-40 s here, nearly all of it its first render of a new scene."""

    def __init__(self, h5_path: Path) -> None:
        with h5py.File(h5_path) as f:
            self.frames = _read_group(f["traj_0"]["obs"])
        root = torch.tensor([[*ROBOT_BASE_POSE.p, *ROBOT_BASE_POSE.q]], dtype=torch.float32)
        self.unwrapped = SimpleNamespace(
            num_envs=1, control_dt=ExecutionConfig().control_dt,
            _episode_seed=np.zeros(1, dtype=np.int64),
            agent=SimpleNamespace(robot=SimpleNamespace(pose=SimpleNamespace(raw_pose=root))))

    def obs(self, step: int) -> dict:
        """The batched (num_envs = 1) observation of ``step``, as the env returns it."""
        def pick(tree):
            return ({k: pick(v) for k, v in tree.items()} if isinstance(tree, dict)
                    else tree[step:step + 1])
        return pick(self.frames)


def _read_group(group: h5py.Group) -> dict:
    return {k: _read_group(v) if isinstance(v, h5py.Group) else torch.as_tensor(v[:])
            for k, v in group.items()}


@pytest.fixture(scope="module")
def env(demo_file) -> RecordedEpisode:
    return RecordedEpisode(demo_file)


class CountingPredictor:
    """Wraps a keyframe predictor and records the phase of every query."""

    def __init__(self, inner) -> None:
        self.inner, self.phases = inner, []

    def predict(self, obs, phase: str):
        self.phases.append(phase)
        return self.inner.predict(obs, phase)


class FakePredictor:
    """Poses that encode the phase and the query count: x = phase id, y = query index."""

    def __init__(self, num_envs: int) -> None:
        self.num_envs, self.calls = num_envs, []

    def predict(self, obs, phase: str):
        self.calls.append(phase)
        pose = torch.zeros(self.num_envs, 7)
        pose[:, 0] = float(phase == "after_grasp")
        pose[:, 1] = float(len(self.calls))
        pose[:, 3] = 1.0
        return SimpleNamespace(pose=lambda: pose)


def test_provider_queries_once_per_phase_and_env():
    predictor = FakePredictor(num_envs=2)
    provider = KeyframeGoalProvider(predictor)
    provider.reset(SimpleNamespace(unwrapped=SimpleNamespace(num_envs=2)))
    closed = [[False, False], [False, False], [True, False], [True, False], [True, True],
              [True, True]]
    goals = [provider({}, step, torch.tensor(c)) for step, c in enumerate(closed)]
    # Grasp for both at step 0; place for env 0 at step 2, for env 1 at step 4.
    assert predictor.calls == ["before_grasp", "after_grasp", "after_grasp"]
    assert provider.queries == [(0, "before_grasp"), (2, "after_grasp"), (4, "after_grasp")]
    assert [g[0, :2].tolist() for g in goals] == [[0, 1], [0, 1], [1, 2], [1, 2], [1, 2], [1, 2]]
    assert [g[1, :2].tolist() for g in goals] == [[0, 1], [0, 1], [0, 1], [0, 1], [1, 3], [1, 3]]
    assert provider.phase.tolist() == [1, 1]
    provider.reset(SimpleNamespace(unwrapped=SimpleNamespace(num_envs=2)))
    provider({}, 0, torch.tensor([False, False]))
    assert predictor.calls[-1] == "before_grasp" and len(provider.queries) == 1
    with pytest.raises(ValueError, match="reset"):
        provider({}, 1, torch.tensor([False]))


def test_canonical_goal_rotation_is_the_side_grasp_then_the_hand_as_it_holds():
    """goal_rotation="canonical": the grasp goal keeps the predicted position with the side
    grasp along the base-to-position line (the scripted mover's orientation); the place goal
    keeps the predicted position with the hand's orientation at the query."""
    from transforms3d.euler import euler2mat
    from transforms3d.quaternions import mat2quat

    predictor = FakePredictor(num_envs=1)
    provider = KeyframeGoalProvider(predictor, goal_rotation="canonical")
    root = torch.tensor([[-0.615, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])
    fake_env = SimpleNamespace(unwrapped=SimpleNamespace(
        num_envs=1, agent=SimpleNamespace(robot=SimpleNamespace(pose=SimpleNamespace(
            raw_pose=root)))))
    provider.reset(fake_env)
    hand = torch.tensor([[0.1, 0.2, 0.3, 0.5, 0.5, 0.5, 0.5]])
    obs = {"extra": {"tcp_pose": hand}}
    grasp = provider(obs, 0, torch.tensor([False]))
    yaw = np.arctan2(1.0, 0.615)  # the fake grasp position is (0, 1, 0)
    expected = mat2quat(euler2mat(0.0, 0.0, yaw) @ euler2mat(0.0, np.pi / 2, 0.0))
    torch.testing.assert_close(grasp[0, 3:7], torch.tensor(expected, dtype=torch.float32))
    assert grasp[0, :3].tolist() == [0.0, 1.0, 0.0]  # the predicted position is kept
    place = provider(obs, 1, torch.tensor([True]))
    torch.testing.assert_close(place[0, 3:7], hand[0, 3:7])
    assert place[0, :3].tolist() == [1.0, 2.0, 0.0]
    with pytest.raises(ValueError, match=r"valid: \['predicted', 'canonical'\]"):
        KeyframeGoalProvider(predictor, goal_rotation="learned")


def test_hierarchical_policy_switches_goal_after_the_close(checkpoints, env):
    policy = make_policy(str(checkpoints["spec"]))
    assert isinstance(policy, HierarchicalPolicy) and policy.control_mode == "pd_ee_pose"
    assert not policy.low_level.execution.ensemble  # the spec's execution overrides
    counter = CountingPredictor(policy.goal_provider.predictor)
    policy.goal_provider.predictor = counter
    model = policy.low_level.model
    predict_chunk, goals = model.predict_chunk, []

    def closing_at_step_one(batch, **kwargs):
        # Stands in for a trained low level that closes the gripper at step 1 (an untrained
        # one opens or closes it at random).
        goals.append(batch["goal"].clone())
        chunk = predict_chunk(batch, **kwargs)
        chunk[..., GRIP] = 0.0 if len(goals) > 1 else GRIPPER_OPEN_WIDTH
        return chunk

    model.predict_chunk = closing_at_step_one
    policy.reset(env)
    for step in range(4):
        action = policy.act(env.obs(step), step)
        assert action.shape == (1, 7) and torch.isfinite(action).all()
    assert counter.phases == ["before_grasp", "after_grasp"]
    assert policy.goal_provider.queries == [(0, "before_grasp"), (2, "after_grasp")]
    grasp, place = (pose_to_9d(policy.goal_provider.goals[:, k]) for k in (0, 1))
    assert not torch.allclose(grasp, place)
    for step, goal in enumerate(goals):
        torch.testing.assert_close(goal, grasp if step < 2 else place)
    # A new episode asks for a new grasp pose.
    policy.reset(env)
    policy.act(env.obs(0), 0)
    assert counter.phases == ["before_grasp", "after_grasp", "before_grasp"]


def test_make_policy_loads_both_hierarchies_and_rejects_bad_specs(checkpoints, env, tmp_path):
    spec_dp = save_hierarchical_spec(tmp_path / "hier_dp.pt", checkpoints["keyframe"],
                                     checkpoints["dp"])
    stored = read_hierarchical_spec(spec_dp)
    assert stored["low_level"].resolve() == checkpoints["dp"].resolve()
    policy = make_policy(str(spec_dp), **EXECUTION)
    assert policy.low_level.model.policy_type == "dp" and not policy.low_level.execution.ensemble
    policy.reset(env)
    assert policy.act(env.obs(0), 0).shape == (1, 7)

    with pytest.raises(ValueError, match="keyframe .*high-level.*make_hierarchical"):
        make_policy(str(checkpoints["keyframe"]))
    with pytest.raises(ValueError, match="high level must be a 'keyframe'"):  # roles swapped
        save_hierarchical_spec(tmp_path / "x.pt", checkpoints["ldp"], checkpoints["keyframe"])
    with pytest.raises(ValueError, match=r"valid low levels: \['ldp', 'dp'\]"):
        save_hierarchical_spec(tmp_path / "x.pt", checkpoints["keyframe"],
                               checkpoints["keyframe"])
    with pytest.raises(ValueError, match="goal_source='keyframe'"):
        save_hierarchical_spec(tmp_path / "x.pt", checkpoints["keyframe"],
                               checkpoints["ldp_only"])
    with pytest.raises(ValueError, match="valid: .*'ensemble'"):
        save_hierarchical_spec(tmp_path / "x.pt", checkpoints["keyframe"], checkpoints["ldp"],
                               ensemble_typo=False)
    torch.save({"policy_type": "hierarchical", "keyframe": "k.pt"}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match=r"missing keys \['low_level'\].*valid keys"):
        make_policy(str(tmp_path / "bad.pt"))
    (tmp_path / "garbage.pt").write_text("not a checkpoint")
    with pytest.raises(ValueError, match="not a hierarchical spec"):
        read_hierarchical_spec(tmp_path / "garbage.pt")
    torch.save({"policy_type": "rvt"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="runnable checkpoint types: ldp, dp, hierarchical"):
        make_policy(str(tmp_path / "other.pt"))
    with pytest.raises(ValueError, match="goal_provider"):
        make_policy(str(spec_dp), goal_provider=None)
    with pytest.raises(FileNotFoundError):
        save_hierarchical_spec(tmp_path / "x.pt", tmp_path / "nope.pt", checkpoints["ldp"])


def test_ldp_only_is_conditioned_on_the_instruction(checkpoints, episodes, env):
    model = _low_level("ldp", episodes, "instruction")
    data = ChunkDataset(episodes, model.horizon, OBS.n_obs_steps, OBS.proprio_history)
    batch = torch.utils.data.default_collate([data[0], data[40]])
    del batch["goal"]  # the flat baseline never sees a goal pose
    other = tokenize("place the red mug on the blue platform carefully")
    assert not torch.equal(batch["instruction_tokens"][0], torch.as_tensor(other))
    swapped = {**batch, "instruction_tokens": torch.as_tensor(other).expand(2, -1)}
    with torch.no_grad():
        cond, cond_other = model.obs_encoder(batch), model.obs_encoder(swapped)
    assert not torch.allclose(cond, cond_other)
    chunks = [model.predict_chunk(b, generator=torch.Generator().manual_seed(0))
              for b in (batch, swapped)]
    assert not torch.allclose(*chunks)

    # Through the policy interface: tokens come from the observation, no goal provider.
    policy = make_policy(str(checkpoints["ldp_only"]), **EXECUTION)
    assert isinstance(policy, ChunkPolicy) and policy.goal_provider is None
    policy.reset(env)
    assert policy.act(env.obs(0), 0).shape == (1, 7)
    with pytest.raises(ValueError, match="takes no goal provider"):
        make_policy(str(checkpoints["ldp_only"]), goal_provider=KeyframeGoalProvider(None))
    with pytest.raises(ValueError, match="pose-conditioned checkpoints only"):
        make_policy(str(checkpoints["ldp_only"]), goal="planner")


@pytest.fixture
def train_ldp_script(monkeypatch):
    """scripts/train_ldp.py as a module (scripts/ is not a package); in-process, because a
    subprocess would pay the simulator's import time again."""
    spec = importlib.util.spec_from_file_location("fmb_train_ldp", REPO / "scripts/train_ldp.py")
    module = importlib.util.module_from_spec(spec)
    # dataclasses resolve the Args annotations through sys.modules.
    monkeypatch.setitem(sys.modules, spec.name, module)
    spec.loader.exec_module(module)
    return module


def test_ldp_only_trains_with_the_cli_flag(demo_file, episodes, tmp_path, train_ldp_script):
    script = train_ldp_script
    vae = LatentDiffusionPolicy(ldp_config(), vae_config()).vae
    vae.action_norm.fit(action_chunks(episodes, vae.cfg.horizon))  # untrained, but usable
    save_checkpoint(tmp_path / "vae.pt", vae, "vae", config_dict(vae=vae.cfg))
    args = tyro.cli(script.Args, default=script.Args(ldp=ldp_config()), args=[
        "--data", str(demo_file), "--vae", str(tmp_path / "vae.pt"),
        "--ldp.obs.goal-source", "instruction", "--ldp.train.batch-size", "4",
        "--run.out", str(tmp_path / "run"), "--run.max-steps", "2"])
    assert args.ldp.obs.goal_source == "instruction"
    script.main(args)
    ckpt = read_checkpoint(tmp_path / "run" / "last.pt")
    assert ckpt["step"] == 2 and ckpt["config"]["policy"]["obs"]["goal_source"] == "instruction"
    assert "obs_encoder.instruction.embed.weight" in ckpt["model"]
    losses = [json.loads(line)["train/loss"]
              for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert len(losses) == 2 and all(math.isfinite(v) for v in losses)


def test_exported_hierarchy_loads_from_safetensors_and_acts_the_same(checkpoints, env, tmp_path):
    """A hierarchical spec exported to one pretrained folder (config.json + model.safetensors
    per part) runs through make_policy and gives the .pt files' actions; a corrupt weights
    file is one clear error naming it."""
    from policies.export import export_pretrained
    from policies.training.checkpoint import WEIGHTS_FILE

    out = export_pretrained(checkpoints["spec"], tmp_path / "model",
                            manifest={"data": "tiny test demo"})
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "keyframe", "low_level"]
    assert (out / "low_level" / WEIGHTS_FILE).is_file()
    assert not list(out.rglob("*.pt"))
    actions = []
    for path in (checkpoints["spec"], out):
        policy = make_policy(str(path))
        assert isinstance(policy, HierarchicalPolicy)
        assert not policy.low_level.execution.ensemble  # the spec's overrides travel along
        policy.reset(env)
        actions.append(torch.cat([policy.act(env.obs(step), step) for step in range(3)]))
    torch.testing.assert_close(actions[0], actions[1])
    # A standalone low level exports and loads the same way.
    low = export_pretrained(checkpoints["ldp"], tmp_path / "ldp")
    assert make_policy(str(low)).model.policy_type == "ldp"
    weights = low / WEIGHTS_FILE
    weights.write_bytes(weights.read_bytes()[:100])
    with pytest.raises(ValueError, match=f"{WEIGHTS_FILE} is corrupt or truncated"):
        make_policy(str(low))
    (low / WEIGHTS_FILE).unlink()
    with pytest.raises(FileNotFoundError, match="export_policy"):
        make_policy(str(low))
