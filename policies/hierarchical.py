"""The full FMB system: the keyframe policy proposes goal poses, the low-level LDP or DP
drives to them (the paper's "RVT-style + LDP" and "RVT-style + DP" rows).

Per episode the keyframe policy is asked twice: for the grasp pose on the first observation
after the reset, and for the place pose on the first observation after the low-level policy
has commanded the gripper closed (the step at which the low-level training labels switch from
the grasp to the place goal). Each answer is cached for the rest of its phase: the keyframe
policy is the slow, low-frequency part of the hierarchy, and a goal that jittered from step to
step would undo the smooth motion the low level is trained for. Releasing the cup is the low
level's own decision, as in the demos.

A hierarchical policy is loaded from a small spec file that names its two checkpoints (and
optionally execution overrides such as the "w/o Ensemble" ablation), so that it runs from the
command line like any other checkpoint:

    python -m scripts.make_hierarchical --keyframe runs/keyframe/last.pt \\
        --low-level runs/ldp/last.pt --out runs/hier_ldp.pt
    python -m scripts.eval --policy runs/hier_ldp.pt --obs-mode rgbd

Exported (``scripts/export_policy.py``), the same system is one pretrained folder: a
``config.json`` holding the spec, with ``keyframe/`` and ``low_level/`` pretrained folders
beside it (each ``config.json`` + ``model.safetensors``).
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any, Protocol

import torch

from policies.base import Policy
from policies.chunk_policy import ChunkPolicy, load_chunk_policy
from policies.goal import side_grasp_quaternion
from policies.runtime.executor import check_execution_overrides
from policies.training.checkpoint import (
    checkpoint_config,
    checkpoint_type,
    is_pretrained_folder,
    read_pretrained_config,
)

SPEC_TYPE = "hierarchical"
SPEC_KEYS = ("policy_type", "keyframe", "low_level")  # required
SPEC_OPTIONAL_KEYS = ("execution", "goal_rotation", "format", "manifest", "env")
# Where the goals' orientations come from: the keyframe policy's rotation head ("predicted",
# RVT's way), or "canonical": the side grasp that approaches horizontally along the line from
# the robot base to the predicted grasp position, and at the place query the hand's current
# orientation (the cup is carried as grasped). Cups are solids of revolution, so every
# horizontal approach through the axis is a valid grasp and the demos' approach directions
# spread over about +-80 deg: a regressed rotation averages them (see docs/keyframe_policy.md).
GOAL_ROTATIONS = ("predicted", "canonical")
PHASE_NAMES = ("before_grasp", "after_grasp")  # index = phase id: 0 -> grasp, 1 -> place
LOW_LEVEL_TYPES = ("ldp", "dp")


class KeyframeSource(Protocol):
    """What the goal provider needs of the keyframe policy (``KeyframePredictor`` in use,
    a counting fake in tests)."""

    def predict(self, obs: dict[str, Any], phase: str) -> Any:
        """A prediction whose ``pose()`` is the (B, 7) world pose (p, wxyz) for ``phase``."""


class KeyframeGoalProvider:
    """A :class:`policies.goal.GoalProvider` backed by the keyframe policy: one query
    per phase and env, cached (see the module docstring)."""

    def __init__(self, predictor: KeyframeSource, goal_rotation: str = "predicted") -> None:
        if goal_rotation not in GOAL_ROTATIONS:
            raise ValueError(f"goal_rotation {goal_rotation!r} invalid; valid: "
                             f"{list(GOAL_ROTATIONS)}")
        self.predictor = predictor
        self.goal_rotation = goal_rotation
        self.robot_base_xy = torch.zeros(0, 2)
        self.num_envs = 0
        self.goals = torch.zeros(0, 2, 7)
        self.known = torch.zeros(0, 2, dtype=torch.bool)
        self.queries: list[tuple[int, str]] = []  # (step, phase) of every keyframe query

    def reset(self, env: Any) -> None:
        self.num_envs = int(env.unwrapped.num_envs)
        if self.goal_rotation == "canonical":
            # The robot knows where its own base stands (a calibration, not scene state).
            root = env.unwrapped.agent.robot.pose.raw_pose
            self.robot_base_xy = root[:, :2].detach().cpu().float()
        self.goals = torch.zeros(self.num_envs, 2, 7)
        self.known = torch.zeros(self.num_envs, 2, dtype=torch.bool)
        self.queries = []

    def __call__(self, obs: Any, step: int, grasp_commanded: torch.Tensor) -> torch.Tensor:
        phase = grasp_commanded.reshape(-1).cpu().long()
        if phase.numel() != self.num_envs:
            raise ValueError(f"the goal provider was reset for {self.num_envs} envs but got "
                             f"{phase.numel()}: call reset(env) at the start of each episode")
        for phase_id, phase_name in enumerate(PHASE_NAMES):
            need = (phase == phase_id) & ~self.known[:, phase_id]
            if not need.any():
                continue
            # The predictor takes the whole batch; envs that already have this phase's goal
            # keep it (with several envs, they enter the place phase at different steps).
            pose = self.predictor.predict(obs, phase_name).pose().detach().cpu().float()
            if pose.shape != (self.num_envs, 7):
                raise ValueError(f"keyframe prediction has shape {tuple(pose.shape)}, "
                                 f"expected ({self.num_envs}, 7)")
            if self.goal_rotation == "canonical":
                pose = pose.clone()
                if phase_id == 0:
                    pose[:, 3:7] = side_grasp_quaternion(pose[:, :3], self.robot_base_xy)
                else:
                    pose[:, 3:7] = obs["extra"]["tcp_pose"][:, 3:7].detach().cpu().float()
            self.goals[need, phase_id] = pose[need]
            self.known[need, phase_id] = True
            self.queries.append((step, phase_name))
        return self.goals[torch.arange(self.num_envs), phase]

    @property
    def phase(self) -> torch.Tensor:
        """(num_envs,) the latest phase each env has had a goal for (0 grasp, 1 place)."""
        return self.known[:, 1].long()


class HierarchicalPolicy(Policy):
    """The keyframe policy's goals behind a pose-conditioned low-level :class:`ChunkPolicy`."""

    control_mode = "pd_ee_pose"
    obs_mode = "rgbd"

    def __init__(self, predictor: KeyframeSource, low_level: ChunkPolicy,
                 name: str | None = None, goal_rotation: str = "predicted") -> None:
        if low_level.goal_source != "keyframe":
            raise ValueError(f"the low-level policy {low_level.name} is conditioned on "
                             f"{low_level.goal_source!r}; the hierarchy needs one trained on "
                             f"keyframe goal poses (goal_source='keyframe')")
        self.goal_provider = KeyframeGoalProvider(predictor, goal_rotation)
        # Replaces the privileged oracle the low level defaults to in standalone evaluation.
        low_level.goal_provider = self.goal_provider
        self.low_level = low_level
        self.name = name or f"hierarchical({low_level.model.policy_type})"

    def reset(self, env: Any) -> None:
        self.low_level.reset(env)

    def act(self, obs: Any, step: int) -> torch.Tensor:
        return self.low_level.act(obs, step)


# -- spec files ---------------------------------------------------------------------------

def _low_level_goal_source(ckpt_config: dict[str, Any]) -> str:
    return ckpt_config["policy"]["obs"]["goal_source"]


def _check_parts(keyframe: Path, low_level: Path) -> None:
    """Fail early, with what would be valid, if the two files are not a keyframe checkpoint
    and a pose-conditioned LDP/DP checkpoint."""
    for role, path in (("keyframe", keyframe), ("low_level", low_level)):
        if not Path(path).exists():
            raise FileNotFoundError(f"{role} checkpoint {path} does not exist")
    kind = checkpoint_type(keyframe)
    if kind != "keyframe":
        raise ValueError(f"keyframe checkpoint {keyframe} holds policy type {kind!r}; the "
                         f"high level must be a 'keyframe' checkpoint (scripts/"
                         f"train_keyframe.py)")
    kind = checkpoint_type(low_level)
    if kind not in LOW_LEVEL_TYPES:
        raise ValueError(f"low_level checkpoint {low_level} holds policy type {kind!r}; valid "
                         f"low levels: {list(LOW_LEVEL_TYPES)}")
    source = _low_level_goal_source(checkpoint_config(low_level))
    if source != "keyframe":
        raise ValueError(f"low_level checkpoint {low_level} is conditioned on {source!r} "
                         f"(an LDP-only baseline, run it on its own); the hierarchy needs "
                         f"goal_source='keyframe'")


def save_hierarchical_spec(path: str | Path, keyframe: str | Path, low_level: str | Path,
                           goal_rotation: str = "predicted", **execution_overrides: Any) -> Path:
    """Write the spec file ``path`` pairing the two checkpoints (checked first). Paths are
    stored relative to the spec's folder, so a run folder can be moved as a whole."""
    path = Path(path)
    _check_parts(Path(keyframe), Path(low_level))
    check_execution_overrides(execution_overrides)
    if goal_rotation not in GOAL_ROTATIONS:
        raise ValueError(f"goal_rotation {goal_rotation!r} invalid; valid: "
                         f"{list(GOAL_ROTATIONS)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    folder = path.parent.resolve()
    spec = {"policy_type": SPEC_TYPE,
            "keyframe": os.path.relpath(Path(keyframe).resolve(), folder),
            "low_level": os.path.relpath(Path(low_level).resolve(), folder),
            "execution": dict(execution_overrides), "goal_rotation": goal_rotation}
    torch.save(spec, path)
    return path


def read_hierarchical_spec(path: str | Path) -> dict[str, Any]:
    """The spec with its checkpoint paths resolved (relative ones against the spec file's
    folder, or against the pretrained folder itself)."""
    path = Path(path)
    if is_pretrained_folder(path):
        spec, base = read_pretrained_config(path), path
    else:
        base = path.parent
        try:
            # Plain strings, bools and numbers: nothing in a spec needs unpickling code.
            spec = torch.load(path, map_location="cpu", weights_only=True)
        except (RuntimeError, EOFError, pickle.UnpicklingError) as err:
            raise ValueError(f"{path} is not a hierarchical spec file "
                             f"({err.__class__.__name__}); write one with python -m "
                             f"scripts.make_hierarchical") from err
    required = ", ".join(SPEC_KEYS)
    if not isinstance(spec, dict) or spec.get("policy_type") != SPEC_TYPE:
        kind = spec.get("policy_type") if isinstance(spec, dict) else type(spec).__name__
        raise ValueError(f"{path} holds {kind!r}, not a {SPEC_TYPE!r} spec; a spec is a dict "
                         f"with keys {required} (and optionally "
                         f"{', '.join(SPEC_OPTIONAL_KEYS)})")
    missing = [k for k in SPEC_KEYS if k not in spec]
    unknown = sorted(set(spec) - set(SPEC_KEYS) - set(SPEC_OPTIONAL_KEYS))
    if missing or unknown:
        raise ValueError(f"spec {path}: missing keys {missing}, unknown keys {unknown}; valid "
                         f"keys: {required} (required), {', '.join(SPEC_OPTIONAL_KEYS)}")
    execution = spec.get("execution") or {}
    if not isinstance(execution, dict):
        raise ValueError(f"spec {path}: 'execution' must be a dict of ExecutionConfig "
                         f"overrides, got {type(execution).__name__}")
    check_execution_overrides(execution)
    resolved = {}
    for key in ("keyframe", "low_level"):
        if not isinstance(spec[key], str | Path):
            raise ValueError(f"spec {path}: {key!r} must be a checkpoint path, got "
                             f"{type(spec[key]).__name__}")
        resolved[key] = base / spec[key]  # an absolute path stays absolute
    goal_rotation = spec.get("goal_rotation", "predicted")
    if goal_rotation not in GOAL_ROTATIONS:
        raise ValueError(f"spec {path}: goal_rotation {goal_rotation!r} invalid; valid: "
                         f"{list(GOAL_ROTATIONS)}")
    return {"policy_type": SPEC_TYPE, **resolved, "execution": execution,
            "goal_rotation": goal_rotation}


def load_hierarchical_policy(path: str | Path, use_ema: bool = True,
                             **execution_overrides: Any) -> HierarchicalPolicy:
    """The policy a spec file describes; ``execution_overrides`` apply on top of the spec's."""
    from policies.keyframe.inference import KeyframePredictor

    if "goal_provider" in execution_overrides:
        raise ValueError("a hierarchical policy's goals come from its keyframe policy; "
                         "goal_provider applies to a standalone low-level checkpoint")
    spec = read_hierarchical_spec(path)
    _check_parts(spec["keyframe"], spec["low_level"])
    overrides = {**spec["execution"], **execution_overrides}
    check_execution_overrides(overrides)
    low_level = load_chunk_policy(spec["low_level"], use_ema=use_ema, **overrides)
    predictor = KeyframePredictor.from_checkpoint(spec["keyframe"])
    return HierarchicalPolicy(predictor, low_level,
                              name=f"hierarchical({low_level.model.policy_type}):{path}",
                              goal_rotation=spec["goal_rotation"])
