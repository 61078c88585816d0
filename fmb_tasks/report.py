"""Results of an evaluation as numbers and tables: per-split aggregates, failure modes,
Markdown tables of one run and of several runs side by side."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from fmb_tasks.splits import EVAL_SPLITS

METRIC_KEYS = ("orientation_error", "max_tilt_deg", "trajectory_smoothness")


def aggregate(outcomes: list[Any]) -> dict[str, Any]:
    """Per split: per-seed SR (%) and success-only OE/MTA/TS, then mean/std across seeds.
    Grasp and place rates (%, over all trials, from the per-trial flags) say how far failed
    trials got; NaN where the log predates the flags.

    A seed with no success has no OE/MTA/TS (NaN); the across-seed mean uses the seeds that
    have them, and is NaN (null in JSON) when none does.
    """
    result: dict[str, Any] = {}
    present = {o.split for o in outcomes}
    for split in [s for s in EVAL_SPLITS if s in present]:
        per_seed = {}
        for seed in sorted({o.seed for o in outcomes if o.split == split}):
            trials = [o for o in outcomes if o.split == split and o.seed == seed]
            wins = [o for o in trials if o.success]
            entry = {"success_rate": 100.0 * len(wins) / len(trials), "trials": len(trials),
                     "successes": len(wins)}
            for key in METRIC_KEYS:
                entry[key] = float(np.mean([getattr(o, key) for o in wins])) if wins else math.nan
            for key, flag in (("grasp_rate", "grasped"), ("place_rate", "placed")):
                entry[key] = 100.0 * sum(getattr(o, flag) for o in trials) / len(trials)
            per_seed[seed] = entry
        summary = {}
        for key in ("success_rate", "grasp_rate", "place_rate", *METRIC_KEYS):
            values = np.array([e[key] for e in per_seed.values()], dtype=float)
            values = values[~np.isnan(values)]
            summary[key] = {"mean": float(values.mean()) if values.size else math.nan,
                            "std": float(values.std()) if values.size else math.nan}
        result[split] = {"per_seed": per_seed, "summary": summary}
    return result


FAILURE_MODES = ("success", "knocked over before a grasp", "never grasped",
                 "grasped, not placed", "placed, spilled", "placed, not upright/released/static")
KNOCKED_OVER_DEG = 45.0


def failure_mode(record: dict[str, Any]) -> str:
    """The first of ``FAILURE_MODES`` that describes a trial (a dict of ``EpisodeOutcome``)."""
    if record["success"]:
        return FAILURE_MODES[0]
    if not record["grasped"]:
        return FAILURE_MODES[1] if record["max_tilt_deg"] > KNOCKED_OVER_DEG else FAILURE_MODES[2]
    if not record["placed"]:
        return FAILURE_MODES[3]
    return FAILURE_MODES[4] if record["spill_fraction"] >= 0.05 else FAILURE_MODES[5]


def failure_modes(records: list[dict[str, Any]]) -> dict[str, dict[str, int]]:
    """Per split: how many trials fall in each of ``FAILURE_MODES``."""
    table: dict[str, dict[str, int]] = {}
    for record in records:
        row = table.setdefault(record["split"], dict.fromkeys(FAILURE_MODES, 0))
        row[failure_mode(record)] += 1
    return table


def failure_table(table: dict[str, dict[str, int]]) -> str:
    lines = ["| split | trials | " + " | ".join(FAILURE_MODES) + " |",
             "|---|---|" + "---|" * len(FAILURE_MODES)]
    for split, row in table.items():
        lines.append(f"| {split} | {sum(row.values())} | "
                     + " | ".join(str(row[m]) for m in FAILURE_MODES) + " |")
    return "\n".join(lines)


def _fmt(stat: dict[str, float], digits: int) -> str:
    if math.isnan(stat["mean"]):
        return "n/a"
    return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def markdown_table(method: str, aggregates: dict[str, Any]) -> str:
    lines = ["| split | method | SR (%) ↑ | OE (rad·s) ↓ | MTA (°) ↓ | TS (m²/s⁶) ↓ |",
             "|---|---|---|---|---|---|"]
    for split, data in aggregates.items():
        s = data["summary"]
        lines.append(f"| {split} | {method} | {_fmt(s['success_rate'], 2)} | "
                     f"{_fmt(s['orientation_error'], 2)} | {_fmt(s['max_tilt_deg'], 2)} | "
                     f"{_fmt(s['trajectory_smoothness'], 2)} |")
    return "\n".join(lines)



def merge_tables(result_files: list[Path], names: list[str] | None = None) -> str:
    """One comparison table (methods as rows, splits as blocks) from several results.json;
    ``names`` (one per file) replace the methods' own names."""
    runs = [json.loads(Path(p).read_text()) for p in result_files]
    if names:
        if len(names) != len(runs):
            raise ValueError(f"{len(names)} names for {len(runs)} results files; give one "
                             f"name per file")
        runs = [{**run, "method": name} for run, name in zip(runs, names)]
    splits = [s for s in EVAL_SPLITS if any(s in r["aggregates"] for r in runs)]
    lines = ["| method | SR (%) ↑ | OE (rad·s) ↓ | MTA (°) ↓ | TS (m²/s⁶) ↓ |",
             "|---|---|---|---|---|"]
    for split in splits:
        lines.append(f"| **{split}** | | | | |")
        for run in runs:
            if split not in run["aggregates"]:
                continue
            s = run["aggregates"][split]["summary"]
            lines.append(f"| {run['method']} | {_fmt(s['success_rate'], 2)} | "
                         f"{_fmt(s['orientation_error'], 2)} | {_fmt(s['max_tilt_deg'], 2)} | "
                         f"{_fmt(s['trajectory_smoothness'], 2)} |")
    return "\n".join(lines)
