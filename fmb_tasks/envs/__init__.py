"""ManiSkill tasks of the FMB suite, one task per module."""
