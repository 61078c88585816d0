"""ManiSkill's trajectory replay tool with the FMB tasks registered.

ManiSkill's own CLI imports only ManiSkill's tasks, so this entry point imports ``fmb_tasks``
first and then hands every flag to it unchanged, e.g.::

    python -m fmb_tasks.replay --traj-path demos/trajectory.h5 -o rgbd --use-env-states --save-traj

``--backend ray [--ray-address ADDR]`` runs the replay's worker shares (``--num-envs N`` of
them) as jobs of :func:`fmb_tasks.jobs.run_jobs` on a Ray cluster instead of ManiSkill's local
process pool. The workers write their shares next to the source file, so on a cluster that path
must be on a file system every node sees; the driver merges them as ManiSkill does.

Two fixes on top. ManiSkill writes a fresh JSON for the replayed file that keeps only its own
episode fields; the extra fields of the source episodes (the demo pipeline's ``fmb`` block:
keyframes, instruction, judge, screening) are copied over, episodes paired by their reset
arguments. And mani-skill 3.0.1's CPU replay with ``--use-env-states --save-traj`` writes the
state of step 1 in place of step 0 in the new file (it drops the first recorded state before
copying "the first" one). After the replay we copy step 0's state back from the source file.
"""

from __future__ import annotations

import json
import multiprocessing
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import h5py

import fmb_tasks  # noqa: F401  (registers the FMB environments with ManiSkill)
from fmb_tasks.jobs import check_backend, run_jobs


def _episodes(json_path: Path) -> list[dict]:
    return json.loads(json_path.read_text()).get("episodes", []) if json_path.exists() else []


def _pair_episodes(source: Path, replayed: Path) -> list[tuple[dict, dict]]:
    """(source episode, replayed episode) pairs, matched in order by their reset arguments
    (replays renumber episodes and skip failed ones)."""
    unmatched = _episodes(source.with_suffix(".json"))
    pairs = []
    for episode in _episodes(replayed.with_suffix(".json")):
        match = next((k for k, e in enumerate(unmatched)
                      if e.get("reset_kwargs") == episode.get("reset_kwargs")), None)
        if match is not None:
            pairs.append((unmatched.pop(match), episode))
    return pairs


def _restore_first_states(source: Path, replayed: Path) -> None:
    """Copy step 0's env state from each source episode into its replayed counterpart.

    Replayed episodes are renumbered (a failed replay is skipped, workers' files are merged),
    so episodes are paired by their reset arguments, in order, not by trajectory name.
    """
    with h5py.File(source, "r") as src, h5py.File(replayed, "r+") as dst:
        for src_episode, episode in _pair_episodes(source, replayed):
            source_traj = f"traj_{src_episode['episode_id']}"
            traj = f"traj_{episode['episode_id']}"
            if traj not in dst or "env_states" not in dst[traj] or source_traj not in src:
                continue
            source_states = src[source_traj]["env_states"]
            names: list[str] = []
            dst[traj]["env_states"].visit(names.append)
            for name in names:
                node = dst[traj]["env_states"][name]
                if (isinstance(node, h5py.Dataset) and name in source_states
                        and node.shape[1:] == source_states[name].shape[1:]):
                    node[0] = source_states[name][0]


def carry_episode_metadata(source: Path, replayed: Path) -> int:
    """Copy fields the replay dropped from each source episode into the replayed JSON.

    Returns the number of episodes that received fields."""
    meta_path = replayed.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    by_id = {e["episode_id"]: e for e in meta.get("episodes", [])}
    updated = 0
    for src_episode, episode in _pair_episodes(source, replayed):
        missing = {k: v for k, v in src_episode.items() if k not in episode}
        if missing:
            by_id[episode["episode_id"]].update(missing)
            updated += 1
    meta_path.write_text(json.dumps(meta, indent=2))
    return updated


def split_backend_flags(argv: list[str]) -> tuple[str, str | None, list[str]]:
    """(backend, ray address, the other flags for ManiSkill's parser)."""
    backend, address, rest = "local", None, []
    flags = iter(argv)
    for flag in flags:
        name, eq, value = flag.partition("=")
        if name in ("--backend", "--ray-address"):
            if not eq:
                value = next(flags, None)
                if value is None:
                    raise ValueError(f"{name} needs a value")
            if name == "--backend":
                backend = value
            else:
                address = value
        else:
            rest.append(flag)
    check_backend(backend)
    return backend, address, rest


def replay_share(job: tuple[int, tuple]) -> tuple[int, Any]:
    """One worker's share of a replay: ManiSkill's per-process function, on any backend."""
    from mani_skill.trajectory import replay_trajectory

    index, share_args = job
    return index, replay_trajectory._main(*share_args)


class _RunnerPool:
    """The part of ``multiprocessing.Pool`` that ManiSkill's replay uses, served by run_jobs."""

    def __init__(self, processes: int, backend: str, address: str | None) -> None:
        self.processes, self.backend, self.address = processes, backend, address

    def imap(self, func: Callable, shares: Iterable[tuple]) -> Iterator[Any]:
        jobs = list(enumerate(shares))
        results: dict[int, Any] = {}
        run_jobs(jobs, replay_share, self.processes,
                 lambda job, result: results.__setitem__(*result),
                 backend=self.backend, ray_address=self.address)
        return iter(results[k] for k in range(len(jobs)))

    def close(self) -> None:
        pass


class _MultiprocessingOn:
    """``multiprocessing`` with ``Pool`` running on another backend of run_jobs."""

    def __init__(self, backend: str, address: str | None) -> None:
        self.backend, self.address = backend, address

    def Pool(self, processes: int) -> _RunnerPool:  # noqa: N802 (multiprocessing's name)
        return _RunnerPool(processes, self.backend, self.address)

    def __getattr__(self, name: str) -> Any:
        return getattr(multiprocessing, name)


def main(argv: list[str] | None = None) -> None:
    from mani_skill.trajectory import replay_trajectory

    backend, address, flags = split_backend_flags(sys.argv[1:] if argv is None else argv)
    args = replay_trajectory.parse_args(flags)
    if backend != "local" and args.num_envs < 2:
        raise ValueError(f"--backend {backend} runs --num-envs worker shares; give "
                         f"--num-envs 2 or more (got {args.num_envs})")
    # ManiSkill's own CLI does this too: CPU replay with --num-envs > 1 uses worker processes,
    # which must start fresh (and so import this module, registering the FMB tasks again).
    multiprocessing.set_start_method("spawn", force=True)
    started = time.time()
    local_mp = replay_trajectory.mp
    if backend != "local":
        replay_trajectory.mp = _MultiprocessingOn(backend, address)
    try:
        replay_trajectory.main(args)
    finally:
        replay_trajectory.mp = local_mp
    if not args.save_traj:
        return
    source = Path(args.traj_path)
    for replayed in source.parent.glob(f"{source.stem}.*.h5"):
        if replayed.stat().st_mtime < started:
            continue
        carry_episode_metadata(source, replayed)
        # The same slip happens with --use-first-env-state, which shares that code path.
        if args.use_env_states or args.use_first_env_state:
            _restore_first_states(source, replayed)


if __name__ == "__main__":
    from fmb_tasks import cli

    cli.run(main, lambda: sys.argv[1:])  # ManiSkill's parser reads the flags in main
