"""ManiSkill's trajectory replay tool with the FMB tasks registered.

ManiSkill's own CLI imports only ManiSkill's tasks, so this entry point imports ``fmb_tasks``
first and then hands every flag to it unchanged, e.g.::

    python -m fmb_tasks.replay --traj-path demos/trajectory.h5 -o rgbd --use-env-states --save-traj

One fix on top: mani-skill 3.0.1's CPU replay with ``--use-env-states --save-traj`` writes the
state of step 1 in place of step 0 in the new file (it drops the first recorded state before
copying "the first" one). After the replay we copy step 0's state back from the source file.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import h5py

import fmb_tasks  # noqa: F401  (registers the FMB environments with ManiSkill)


def _restore_first_states(source: Path, replayed: Path) -> None:
    with h5py.File(source, "r") as src, h5py.File(replayed, "r+") as dst:
        for traj in dst:
            if traj not in src or "env_states" not in dst[traj]:
                continue
            source_states = src[traj]["env_states"]
            names: list[str] = []
            dst[traj]["env_states"].visit(names.append)
            for name in names:
                node = dst[traj]["env_states"][name]
                if isinstance(node, h5py.Dataset) and name in source_states:
                    node[0] = source_states[name][0]


def main(argv: list[str] | None = None) -> None:
    import multiprocessing as mp

    from mani_skill.trajectory import replay_trajectory

    args = replay_trajectory.parse_args(sys.argv[1:] if argv is None else argv)
    # ManiSkill's own CLI does this too: CPU replay with --num-envs > 1 uses worker processes,
    # which must start fresh (and so import this module, registering the FMB tasks again).
    mp.set_start_method("spawn", force=True)
    started = time.time()
    replay_trajectory.main(args)
    if args.use_env_states and args.save_traj:
        source = Path(args.traj_path)
        for replayed in source.parent.glob(f"{source.stem}.*.h5"):
            if replayed.stat().st_mtime >= started:
                _restore_first_states(source, replayed)


if __name__ == "__main__":
    main()
