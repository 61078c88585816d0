"""How the failed trials of an evaluation failed, per split, from its episodes.jsonl.

    python scripts/failure_report.py runs/eval_ldp/episodes.jsonl
    python scripts/failure_report.py runs/eval_ldp/episodes.jsonl --contact-sheet failures.png

Classes, in order (the first that applies): knocked over before a grasp (never grasped, peak
tilt over 45 deg); never grasped; grasped but not placed (dropped or never reached the
platform); placed but spilled 5% or more; placed but not upright or not released/static.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import tyro

from fmb_tasks import cli
from fmb_tasks.contact_sheet import contact_sheet, save_image
from fmb_tasks.jobs import JsonlLog
from fmb_tasks.report import failure_mode, failure_modes, failure_table


@dataclass
class Args:
    log: tyro.conf.Positional[Path]
    """An evaluation's episodes.jsonl, or the --out folder of scripts/eval.py holding it."""
    contact_sheet: Path | None = None
    """Also write a PNG of the failed trials' snapshot strips, labelled with what failed."""
    max_trials: int = 24
    """At most this many failed trials on the contact sheet (in log order per split)."""


def main(args: Args) -> None:
    log = args.log / "episodes.jsonl" if args.log.is_dir() else args.log
    if not log.is_file():
        raise FileNotFoundError(f"no evaluation log {log} (scripts/eval.py writes "
                                f"episodes.jsonl in its --out folder)")
    records = list(JsonlLog(log, key=lambda r: (r["split"], r["seed"],
                                                     r["config_index"])).load().values())
    print(failure_table(failure_modes(records)))
    if args.contact_sheet is not None:
        failed = [r for r in records if not r["success"] and r.get("frames")]
        entries = [(f"{r['split']} cfg {r['config_index']} seed {r['seed']}: "
                    f"{failure_mode(r)}, spill {100 * r['spill_fraction']:.1f}%, tilt "
                    f"{r['max_tilt_deg']:.1f} deg, {r['cup_instance']}", Path(r["frames"]))
                   for r in failed[: args.max_trials]]
        save_image(contact_sheet(entries), args.contact_sheet)
        print(f"wrote {args.contact_sheet}: {len(entries)} of {len(failed)} failed trials "
              f"with frames")


if __name__ == "__main__":
    cli.run(main, Args)
