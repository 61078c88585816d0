"""Results of an evaluation as numbers and tables: per-split aggregates, failure modes,
Markdown tables of one run and of several runs side by side."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from fmb_tasks.splits import EVAL_SPLITS
from fmb_tasks.stats import bootstrap_interval, wilson_interval

METRIC_KEYS = ("orientation_error", "max_tilt_deg", "trajectory_smoothness")
# Rate key -> the per-trial flag it counts (success_rate counts ``success``).
RATE_FLAGS = {"success_rate": "success", "grasp_rate": "grasped", "place_rate": "placed"}
CONFIDENCE = 0.95


def _rate(trials: list[Any], flag: str) -> dict[str, Any]:
    """Pooled rate (%) of ``flag`` over ``trials`` with its Wilson interval (%); NaN when a
    trial predates the flag (logged before it existed)."""
    values = [getattr(o, flag, None) for o in trials]
    if any(v is None for v in values):
        return {"mean": math.nan, "low": math.nan, "high": math.nan, "trials": len(trials),
                "successes": None}
    hits = sum(bool(v) for v in values)
    low, high = wilson_interval(hits, len(trials), CONFIDENCE)
    return {"mean": 100.0 * hits / len(trials), "low": 100.0 * low, "high": 100.0 * high,
            "trials": len(trials), "successes": hits}


def _metric(wins: list[Any], key: str) -> dict[str, Any]:
    """Mean of a continuous metric over the successful trials with its bootstrap interval."""
    values = np.array([getattr(o, key) for o in wins], dtype=float)
    values = values[~np.isnan(values)]
    low, high = bootstrap_interval(values, CONFIDENCE)
    return {"mean": float(values.mean()) if values.size else math.nan, "low": low,
            "high": high, "n": int(values.size)}


def aggregate(outcomes: list[Any]) -> dict[str, Any]:
    """Per split: ``per_seed`` entries and a ``summary`` pooled over all trials of all seeds.

    ``outcomes`` are ``EpisodeOutcome``s (or anything with their attributes). Per seed: SR,
    grasp and place rate (%, over all the seed's trials) and OE/MTA/TS averaged over its
    successful trials (NaN without a success).

    Summary, for each of ``RATE_FLAGS``: ``mean`` (pooled rate, %), ``low``/``high`` (Wilson
    95% interval, %), ``trials``, ``successes`` (trials with the flag set). For each of
    ``METRIC_KEYS``: ``mean`` over the successful trials of all seeds, ``low``/``high`` (95%
    percentile bootstrap over those trials), ``n`` (how many). Every entry also has
    ``seed_mean`` and ``seed_std`` (population std) of the per-seed values, over the seeds
    that have one; NaN (``NaN`` in the JSON) where nothing is defined. Pooling trials, not
    averaging seeds, gives an interval even for one seed; with equal trials per seed the
    pooled rate equals the mean of the per-seed rates.
    """
    result: dict[str, Any] = {}
    present = {o.split for o in outcomes}
    for split in [s for s in EVAL_SPLITS if s in present]:
        in_split = [o for o in outcomes if o.split == split]
        per_seed = {}
        for seed in sorted({o.seed for o in in_split}):
            trials = [o for o in in_split if o.seed == seed]
            wins = [o for o in trials if o.success]
            entry = {"success_rate": 100.0 * len(wins) / len(trials), "trials": len(trials),
                     "successes": len(wins)}
            for key in METRIC_KEYS:
                entry[key] = float(np.mean([getattr(o, key) for o in wins])) if wins else math.nan
            for key in ("grasp_rate", "place_rate"):
                entry[key] = _rate(trials, RATE_FLAGS[key])["mean"]
            per_seed[seed] = entry
        wins = [o for o in in_split if o.success]
        summary = {key: _rate(in_split, flag) for key, flag in RATE_FLAGS.items()}
        summary |= {key: _metric(wins, key) for key in METRIC_KEYS}
        for key, stat in summary.items():
            values = np.array([e[key] for e in per_seed.values()], dtype=float)
            values = values[~np.isnan(values)]
            stat["seed_mean"] = float(values.mean()) if values.size else math.nan
            stat["seed_std"] = float(values.std()) if values.size else math.nan
        result[split] = {"per_seed": per_seed, "summary": summary}
    return result


def aggregate_records(records: list[dict[str, Any]]) -> dict[str, Any]:
    """``aggregate`` of trials given as dicts (``results.json``'s ``episodes``, the lines of
    ``episodes.jsonl``); a flag missing from an old record counts as unknown, not False."""
    return aggregate([SimpleNamespace(**{"grasped": None, "placed": None, **r})
                      for r in records])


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


RATE_COLUMNS = (("success_rate", "SR (%) ↑"), ("grasp_rate", "grasp (%) ↑"),
                ("place_rate", "place (%) ↑"))
METRIC_COLUMNS = (("orientation_error", "OE (rad·s) ↓"), ("max_tilt_deg", "MTA (°) ↓"),
                  ("trajectory_smoothness", "TS (m²/s⁶) ↓"))
# The paper's Table I columns first (SR, OE, MTA, TS), then how far the trials got.
COLUMNS = (RATE_COLUMNS[0], *METRIC_COLUMNS, *RATE_COLUMNS[1:])
TABLE_NOTE = ("Rates: % of all trials, pooled over seeds, [Wilson 95% interval]. OE, MTA, TS: "
              "mean over the successful trials [95% percentile bootstrap over them].")


def _fmt(stat: dict[str, Any] | None, digits: int) -> str:
    """``mean [low, high]``; the mean alone where there is no interval (an old results file)."""
    mean = (stat or {}).get("mean")
    if mean is None or math.isnan(mean):
        return "n/a"
    low, high = stat.get("low"), stat.get("high")
    if low is None or high is None or math.isnan(low) or math.isnan(high):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def _cells(summary: dict[str, Any]) -> str:
    trials = summary.get("success_rate", {}).get("trials")
    cells = ["?" if trials is None else str(trials)]
    cells += [_fmt(summary.get(key), 1 if key in RATE_FLAGS else 2) for key, _ in COLUMNS]
    return " | ".join(cells)


def _header(first: list[str]) -> list[str]:
    names = [*first, "trials", *(title for _, title in COLUMNS)]
    return ["| " + " | ".join(names) + " |", "|" + "---|" * len(names)]


def markdown_table(method: str, aggregates: dict[str, Any]) -> str:
    """One run's table: a row per split (``aggregate``'s output), then ``TABLE_NOTE``."""
    lines = _header(["split", "method"])
    for split, data in aggregates.items():
        lines.append(f"| {split} | {method} | {_cells(data['summary'])} |")
    return "\n".join(lines) + "\n\n" + TABLE_NOTE


# Settings that only choose which trials a run holds: runs that differ in them still pool.
POOLABLE = ("splits", "seeds", "num_configs")
# Settings renamed since some runs were written: old name -> new name (read, never written).
RENAMED_SETTINGS = {"image_size": "camera_size"}


def stored_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """A run's stored settings under today's names."""
    return {RENAMED_SETTINGS.get(k, k): v for k, v in settings.items()}


def pooled_runs(result_files: list[Path],
                names: list[str] | None = None) -> list[tuple[str, list[dict[str, Any]]]]:
    """The trials (``episodes`` records) of each row, in order of first appearance: files
    with the same name (``names``, one per file, else each run's ``method``) pool into one
    row, e.g. one results file per seed or per split. A trial (split, seed, config) held by
    two files of one row would count twice, so it raises; files of one row whose settings
    differ beyond ``POOLABLE`` (another liquid solver, another step limit) give a warning."""
    runs = [json.loads(Path(p).read_text()) for p in result_files]
    if names:
        if len(names) != len(runs):
            raise ValueError(f"{len(names)} names for {len(runs)} results files; give one "
                             f"name per file")
    else:
        names = [run["method"] for run in runs]
    rows: dict[str, list[dict[str, Any]]] = {}
    holder: dict[tuple[str, str, int, int], Path] = {}
    protocol: dict[str, tuple[Path, dict[str, Any]]] = {}
    for path, run, name in zip(result_files, runs, names):
        if "episodes" not in run:
            raise ValueError(f"{path} has no per-trial 'episodes' (not a results.json of "
                             f"scripts/eval.py?)")
        settings = {k: v for k, v in stored_settings(run.get("settings", {})).items()
                    if k not in POOLABLE}
        first, seen = protocol.setdefault(name, (Path(path), settings))
        for key in sorted(settings.keys() & seen.keys()):
            if settings[key] != seen[key]:
                warnings.warn(f"the row {name!r} pools runs with different {key}: "
                              f"{seen[key]!r} in {first}, {settings[key]!r} in {path}",
                              stacklevel=2)
        for record in run["episodes"]:
            key = (name, record["split"], record["seed"], record["config_index"])
            if key in holder:
                raise ValueError(f"{holder[key]} and {path} both hold {key[1]} seed {key[2]} "
                                 f"config {key[3]} for the row {name!r}; files with one name "
                                 f"pool their trials, so give them different names")
            holder[key] = Path(path)
            rows.setdefault(name, []).append(record)
    return list(rows.items())


def merge_tables(result_files: list[Path], names: list[str] | None = None,
                 per_seed: bool = False) -> str:
    """One comparison table (methods as rows, splits as blocks) from several results.json,
    rows pooled as in ``pooled_runs``; ``per_seed`` adds a row per seed under each row that
    pools several seeds."""
    rows = [(name, records, aggregate_records(records))
            for name, records in pooled_runs(result_files, names)]
    splits = [s for s in EVAL_SPLITS if any(s in aggregates for _, _, aggregates in rows)]
    lines = _header(["method"])
    blank = " |" * (len(COLUMNS) + 1)
    for split in splits:
        lines.append(f"| **{split}** |{blank}")
        for name, records, aggregates in rows:
            if split not in aggregates:
                continue
            lines.append(f"| {name} | {_cells(aggregates[split]['summary'])} |")
            seeds = list(aggregates[split]["per_seed"])
            if not per_seed or len(seeds) < 2:  # one seed: its row would repeat the pooled one
                continue
            for seed in seeds:
                alone = aggregate_records([r for r in records
                                           if r["split"] == split and r["seed"] == seed])
                lines.append(f"| ↳ seed {seed} | {_cells(alone[split]['summary'])} |")
    return "\n".join(lines) + "\n\n" + TABLE_NOTE
