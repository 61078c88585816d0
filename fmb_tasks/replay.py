"""ManiSkill's trajectory replay tool with the FMB tasks registered.

ManiSkill's own CLI imports only ManiSkill's tasks, so this entry point imports ``fmb_tasks``
first and then hands every flag to it unchanged, e.g.::

    python -m fmb_tasks.replay --traj-path demos/trajectory.h5 -o rgbd --use-env-states --save-traj
"""

from __future__ import annotations

import sys

import fmb_tasks  # noqa: F401  (registers the FMB environments with ManiSkill)


def main(argv: list[str] | None = None) -> None:
    from mani_skill.trajectory import replay_trajectory

    args = replay_trajectory.parse_args(sys.argv[1:] if argv is None else argv)
    replay_trajectory.main(args)


if __name__ == "__main__":
    main()
