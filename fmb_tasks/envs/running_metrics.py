"""The task's running episode metrics (OE, MTA, TS, and whether the cup was ever grasped),
accumulated at every control step in one ``(num_envs, Acc.SIZE)`` tensor that the env keeps in
its state dict, so that a replay from env states reproduces them."""

from __future__ import annotations

import torch

from fmb_tasks import metrics


class Acc:
    """Columns of the running episode metrics, ``(num_envs, SIZE)``, kept in the state dict
    (``state["task"]["accumulators"]``) so that a replay from env states reproduces them."""

    STEPS = 0  # control steps so far
    OE = 1  # orientation error so far (rad s)
    MAX_TILT = 2  # rad
    JERK_SQ_SUM = 3  # sum of squared TCP jerk norms (m^2 / s^6)
    JERK_COUNT = 4
    EVER_GRASPED = 5  # 0 or 1
    LAST_TILT = 6  # rad, the previous sample of the trapezoid
    TCP_HISTORY = slice(7, 16)  # the last three TCP positions, oldest first (m)
    SIZE = 16


def accumulate(acc: torch.Tensor, tilt: torch.Tensor, tcp: torch.Tensor, dt: float) -> None:
    """Running OE (trapezoid), MTA and TS over control-step samples, with the one-step
    formulas of ``fmb_tasks.metrics`` (whose series functions give the same numbers from
    the ``info`` series of the same steps). Updates ``acc`` in place; ``Acc.EVER_GRASPED`` is
    left to the task, which has the contact query."""
    steps = acc[:, Acc.STEPS]
    has_prev = steps >= 1
    increment = metrics.trapezoid(acc[:, Acc.LAST_TILT], tilt, dt)
    acc[:, Acc.OE] += torch.where(has_prev, increment, 0.0)
    acc[:, Acc.MAX_TILT] = torch.maximum(acc[:, Acc.MAX_TILT], tilt)
    hist = acc[:, Acc.TCP_HISTORY].view(-1, 3, 3)  # oldest first
    third = metrics.jerk(hist[:, 0], hist[:, 1], hist[:, 2], tcp, dt)
    has_jerk = steps >= 3
    acc[:, Acc.JERK_SQ_SUM] += torch.where(has_jerk, (third**2).sum(-1), 0.0)
    acc[:, Acc.JERK_COUNT] += has_jerk.float()
    acc[:, Acc.LAST_TILT] = tilt
    acc[:, Acc.TCP_HISTORY] = torch.cat([hist[:, 1], hist[:, 2], tcp], dim=-1)
    acc[:, Acc.STEPS] += 1
