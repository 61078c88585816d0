"""The evaluation protocol: aggregation by hand, determinism, a smoke run, resume, policy lookup."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from fmb_tasks.evaluation import EpisodeOutcome, EvalSettings, evaluate
from fmb_tasks.report import aggregate, merge_tables
from policies.registry import make_policy


def _outcome(split, seed, index, success, oe=0.0, mta=0.0, ts=0.0):
    return EpisodeOutcome(split=split, seed=seed, config_index=index, success=success,
                          spill_fraction=0.0, orientation_error=oe, max_tilt_deg=mta,
                          trajectory_smoothness=ts, steps=10)


def test_aggregate_matches_hand_computation():
    outcomes = [
        # seed 0: 2 of 3 succeed; the failure's huge metrics must not count.
        _outcome("in_domain", 0, 0, True, oe=0.2, mta=4.0, ts=100.0),
        _outcome("in_domain", 0, 1, True, oe=0.4, mta=8.0, ts=300.0),
        _outcome("in_domain", 0, 2, False, oe=9.0, mta=90.0, ts=1e6),
        # seed 1: 1 of 3
        _outcome("in_domain", 1, 0, True, oe=0.6, mta=6.0, ts=200.0),
        _outcome("in_domain", 1, 1, False, oe=5.0, mta=50.0, ts=5e5),
        _outcome("in_domain", 1, 2, False),
        # a split nobody solves
        _outcome("ood_object", 0, 0, False, oe=1.0),
        _outcome("ood_object", 1, 0, False, oe=1.0),
    ]
    result = aggregate(outcomes)
    seed0 = result["in_domain"]["per_seed"][0]
    assert seed0["success_rate"] == pytest.approx(200 / 3)
    assert seed0["orientation_error"] == pytest.approx(0.3)
    assert seed0["max_tilt_deg"] == pytest.approx(6.0)
    assert seed0["trajectory_smoothness"] == pytest.approx(200.0)
    summary = result["in_domain"]["summary"]
    # Pooled over both seeds: 3 of 6 trials, Wilson 95% [18.76, 81.24] %.
    sr = summary["success_rate"]
    assert (sr["mean"], sr["trials"], sr["successes"]) == (pytest.approx(50.0), 6, 3)
    assert (sr["low"], sr["high"]) == pytest.approx((18.7616, 81.2384), abs=1e-3)
    # Across seeds: mean(66.67, 33.33) = 50, population std 16.67.
    assert sr["seed_mean"] == pytest.approx(50.0) and sr["seed_std"] == pytest.approx(50 / 3)
    # OE over the three successes (0.2, 0.4, 0.6), not the mean of the seeds' 0.3 and 0.6.
    oe = summary["orientation_error"]
    assert oe["mean"] == pytest.approx(0.4) and oe["n"] == 3
    assert 0.2 <= oe["low"] < 0.4 < oe["high"] <= 0.6
    assert oe["seed_mean"] == pytest.approx(0.45) and oe["seed_std"] == pytest.approx(0.15)
    zero = result["ood_object"]["summary"]
    assert zero["success_rate"]["mean"] == 0.0 and zero["success_rate"]["low"] == 0.0
    assert zero["success_rate"]["high"] == pytest.approx(65.762, abs=1e-3)  # 0 of 2
    assert zero["orientation_error"]["n"] == 0
    assert all(math.isnan(zero["orientation_error"][k]) for k in ("mean", "low", "high",
                                                                 "seed_mean", "seed_std"))


def test_grasp_and_place_rates_count_all_trials():
    flags = [(True, True), (True, False), (False, False)]
    outcomes = [EpisodeOutcome(split="in_domain", seed=0, config_index=i, success=i == 0,
                               spill_fraction=0.0, orientation_error=0.0, max_tilt_deg=0.0,
                               trajectory_smoothness=0.0, steps=10, grasped=g, placed=p)
                for i, (g, p) in enumerate(flags)]
    outcomes.append(_outcome("ood_scene", 0, 0, False))  # flags default to False
    result = aggregate(outcomes)
    seed0 = result["in_domain"]["per_seed"][0]
    assert seed0["grasp_rate"] == pytest.approx(200 / 3)
    assert seed0["place_rate"] == pytest.approx(100 / 3)
    grasp = result["in_domain"]["summary"]["grasp_rate"]
    assert grasp["mean"] == pytest.approx(200 / 3)
    assert (grasp["successes"], grasp["trials"]) == (2, 3)
    assert result["in_domain"]["summary"]["place_rate"]["successes"] == 1
    assert result["ood_scene"]["summary"]["grasp_rate"]["mean"] == 0.0


def _results_file(path, method, outcomes):
    """A results.json as scripts/eval.py writes it, from hand-made outcomes."""
    from dataclasses import asdict

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"method": method, "settings": {},
                                "aggregates": aggregate(outcomes),
                                "episodes": [asdict(o) for o in outcomes]}))
    return path


def _seed_run(split, seed, successes, trials=50, oe=0.11):
    return [_outcome(split, seed, i, i < successes, oe=oe, mta=2.0, ts=40.0)
            for i in range(trials)]


def test_tables_print_rates_with_wilson_intervals():
    from fmb_tasks.report import markdown_table

    # 38 of 50 -> 76.0 [62.6, 85.7]; a constant OE has a zero-width bootstrap interval.
    table = markdown_table("m", aggregate(_seed_run("in_domain", 0, 38)))
    row = next(line for line in table.splitlines() if line.startswith("| in_domain |"))
    assert row.startswith("| in_domain | m | 50 | 76.0 [62.6, 85.7] | 0.11 [0.11, 0.11] | ")
    assert "±" not in table and "Wilson 95%" in table
    header = table.splitlines()[0]
    assert header.count("|") == row.count("|") and "grasp (%)" in header
    # No success: no OE/MTA/TS.
    none = markdown_table("m", aggregate(_seed_run("ood_scene", 0, 0, trials=10)))
    assert "| 0.0 [0.0, 27.8] | n/a | n/a | n/a |" in none


def test_merge_tables_pools_files_with_one_name_and_adds_seed_rows(tmp_path):
    seed0 = _results_file(tmp_path / "s0" / "results.json", "ldp", _seed_run("in_domain", 0, 40))
    seed1 = _results_file(tmp_path / "s1" / "results.json", "ldp", _seed_run("in_domain", 1, 36))
    # Another split of the same method in its own file, as docs/table1.md is made.
    ood = _results_file(tmp_path / "ood" / "results.json", "ldp", _seed_run("ood_scene", 0, 45))
    other = _results_file(tmp_path / "x" / "results.json", "expert",
                          _seed_run("in_domain", 0, 50))
    table = merge_tables([seed0, seed1, ood, other])  # same method: pooled by default
    lines = table.splitlines()
    # 76 of 100 trials: one row with the pooled interval, narrower than one seed's.
    assert "| ldp | 100 | 76.0 [66.8, 83.3] |" in table
    assert sum(line.startswith("| ldp |") for line in lines) == 2  # in_domain and ood_scene
    assert "| expert | 50 | 100.0 [92.9, 100.0] |" in table and "↳" not in table
    named = merge_tables([seed0, seed1, other], ["LDP", "LDP", "expert"], per_seed=True)
    rows = [line.split(" | ")[0] for line in named.splitlines()[3:] if line.startswith("|")]
    assert rows == ["| LDP", "| ↳ seed 0", "| ↳ seed 1", "| expert"]  # one seed: no seed row
    assert "| ↳ seed 0 | 50 | 80.0 [67.0, 88.8] |" in named
    assert "| ↳ seed 1 | 50 | 72.0 [58.3, 82.5] |" in named
    apart = merge_tables([seed0, seed1], ["seed 0", "seed 1"])
    assert "| seed 0 | 50 | 80.0 [67.0, 88.8] |" in apart
    # The same trial twice would count twice.
    with pytest.raises(ValueError, match="both hold in_domain seed 0 config 0"):
        merge_tables([seed0, seed0])
    with pytest.raises(ValueError, match="one name per file"):
        merge_tables([seed0], ["x", "y"])
    # Pooling runs of another protocol is allowed, but said.
    wcsph = json.loads(seed1.read_text()) | {"settings": {"liquid_scheme": "wcsph"}}
    (tmp_path / "s1" / "results.json").write_text(json.dumps(wcsph))
    (tmp_path / "s0" / "results.json").write_text(
        json.dumps(json.loads(seed0.read_text()) | {"settings": {"liquid_scheme": "pbf"}}))
    with pytest.warns(UserWarning, match="different liquid_scheme: 'pbf' in .*'wcsph' in"):
        merge_tables([seed0, seed1], ["LDP", "LDP"])
    # A run written before camera_size had its name is compared under today's name.
    (tmp_path / "s0" / "results.json").write_text(
        json.dumps(json.loads(seed0.read_text()) | {"settings": {"image_size": 64}}))
    (tmp_path / "s1" / "results.json").write_text(
        json.dumps(json.loads(seed1.read_text()) | {"settings": {"camera_size": 128}}))
    with pytest.warns(UserWarning, match="different camera_size: 64 in .*128 in"):
        merge_tables([seed0, seed1], ["LDP", "LDP"])


def test_aggregate_records_leaves_unlogged_flags_unknown():
    from fmb_tasks.report import aggregate_records

    old = [{"split": "in_domain", "seed": 0, "config_index": i, "success": i == 0,
            "spill_fraction": 0.0, "orientation_error": 0.1, "max_tilt_deg": 1.0,
            "trajectory_smoothness": 5.0, "steps": 10} for i in range(4)]
    summary = aggregate_records(old)["in_domain"]["summary"]
    assert summary["success_rate"]["mean"] == 25.0
    assert math.isnan(summary["grasp_rate"]["mean"]) and summary["grasp_rate"]["successes"] is None


def test_make_table_cli_pools_and_plots(tmp_path):
    import cv2

    files = [str(_results_file(tmp_path / f"s{seed}" / "results.json", "ldp",
                               _seed_run("in_domain", seed, 30 + seed))) for seed in (0, 1)]
    out = subprocess.run([sys.executable, "scripts/make_table.py", *files,
                          str(tmp_path / "s0"), "--names", "LDP", "LDP", "again",
                          "--per-seed", "--plot", str(tmp_path / "plots")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "| LDP | 100 | 61.0 [51.2, 70.0] |" in out.stdout and "| ↳ seed 1 |" in out.stdout
    for name in ("success_rate.png", "tilt_spill.png"):
        image = cv2.imread(str(tmp_path / "plots" / name))
        assert image is not None and image.shape[0] > 300 and image.std() > 10


def test_policy_lookup_errors_name_the_choices(tmp_path):
    with pytest.raises(ValueError, match="expert, scripted, random"):
        make_policy("pi05")
    with pytest.raises(FileNotFoundError):
        make_policy(str(tmp_path / "missing.pt"))
    import torch

    torch.save({"policy_type": "pi05"}, tmp_path / "pi05.pt")
    with pytest.raises(ValueError, match="runnable checkpoint types: ldp, dp, hierarchical"):
        make_policy(str(tmp_path / "pi05.pt"))
    torch.save({"policy_type": "hierarchical"}, tmp_path / "hier.pt")
    with pytest.raises(ValueError, match="missing keys"):
        make_policy(str(tmp_path / "hier.pt"))
    torch.save({"policy_type": "ldp"}, tmp_path / "ldp.pt")
    with pytest.raises(ValueError, match="incomplete"):
        make_policy(str(tmp_path / "ldp.pt"))


def test_policy_options_parse_and_reach_the_policy():
    from scripts.eval import parse_options

    assert parse_options(["goal=scripted", "ensemble=false", "latency_s=0.1"]) == {
        "goal": "scripted", "ensemble": False, "latency_s": 0.1}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_options(["ensemble"])
    assert make_policy("expert", grasps_to_plan=2).grasps_to_plan == 2
    with pytest.raises(ValueError, match="does not take options"):
        make_policy("scripted", ensemble=False)


def test_bad_settings_raise():
    with pytest.raises(ValueError, match="valid splits"):
        EvalSettings(policy="scripted", splits=("test",)).validate()
    with pytest.raises(ValueError, match="not on the training split"):
        EvalSettings(policy="scripted", splits=("train",)).validate()
    with pytest.raises(ValueError, match="1..50"):
        EvalSettings(policy="scripted", num_configs=51).validate()
    with pytest.raises(ValueError, match="camera_size must be >= 16 px, got 8"):
        EvalSettings(policy="scripted", camera_size=8).validate()
    with pytest.raises(ValueError, match="distinct seeds"):
        EvalSettings(policy="scripted", seeds=(0, 0)).validate()
    with pytest.raises(ValueError, match="physx_cpu"):
        EvalSettings(policy="scripted", sim_backend="gpu").validate()
    with pytest.raises(ValueError, match=r"valid: \['pbf', 'wcsph'\]"):
        EvalSettings(policy="scripted", liquid_scheme="sph").validate()


def test_smoke_all_splits_deterministic_and_resumable(tmp_path):
    # Rigid task (fluid off) to keep the suite fast; the liquid has its own tests.
    settings = EvalSettings(policy="scripted", num_configs=1, seeds=(0,), fluid=False)
    first = evaluate(settings, tmp_path / "a", make_policy, videos_per_split=0, num_workers=2)
    assert set(first["aggregates"]) == {"in_domain", "ood_object", "ood_scene",
                                        "ood_object_scene"}
    for data in first["aggregates"].values():
        assert data["per_seed"][0]["trials"] == 1
    episodes = first["episodes"]
    # A trial runs max_steps unless its outcome settled first (``Settle``): success held for
    # settle_steps, or the spill past the threshold.
    assert all(e["steps"] == settings.max_steps or e["settled"] for e in episodes)
    assert sum(e["success"] for e in episodes) >= 3  # the scripted reference solves config 0s
    settled = [e for e in episodes if e["settled"] == "success held"]
    assert settled and all(e["success"] and e["steps"] < settings.max_steps for e in settled)
    # A success implies the stage flags; a failure records how far it got.
    assert all(e["grasped"] and e["placed"] for e in episodes if e["success"])

    # Same trial twice on the CPU backend: identical metrics.
    again = evaluate(EvalSettings(policy="scripted", splits=("in_domain",), num_configs=1,
                                  seeds=(0,), fluid=False), tmp_path / "b", make_policy,
                     videos_per_split=0)
    assert again["episodes"][0] == episodes[0]

    # Resume: a finished run recomputes nothing and gives the same results; a torn last line
    # (a run killed mid-write) only costs that trial.
    log = tmp_path / "a" / "episodes.jsonl"
    lines_before = log.read_text().count("\n")
    log.write_text(log.read_text() + '{"split": "in_dom')
    # A run stored before camera_size had its name resumes.
    stored = tmp_path / "a" / "settings.json"
    stored.write_text(stored.read_text().replace('"camera_size"', '"image_size"'))
    resumed = evaluate(settings, tmp_path / "a", make_policy, videos_per_split=0)
    assert log.read_text().count("\n") == lines_before
    assert json.dumps(resumed["aggregates"]) == json.dumps(first["aggregates"])
    with pytest.raises(ValueError, match="other settings"):
        evaluate(EvalSettings(policy="random", num_configs=1, seeds=(0,), fluid=False),
                 tmp_path / "a", make_policy)

    # Both runs are "scripted" and hold the same in_domain trial: pooling them would count it
    # twice, so they need names of their own.
    with pytest.raises(ValueError, match="both hold in_domain seed 0 config 0"):
        merge_tables([tmp_path / "a" / "results.json", tmp_path / "b" / "results.json"])
    named = merge_tables([tmp_path / "a" / "results.json", tmp_path / "b" / "results.json"],
                         ["scripted A", "scripted B"])
    assert named.count("| scripted A | 1 |") == 4 and named.count("| scripted B | 1 |") == 1
    assert "**ood_scene**" in named


def test_make_table_cli_rejects_missing_files(tmp_path):
    out = subprocess.run([sys.executable, "scripts/make_table.py", str(tmp_path / "x.json")],
                         capture_output=True, text=True)
    assert out.returncode == 2 and "no such results file" in out.stderr
    assert "Traceback" not in out.stderr and len(out.stderr.strip().splitlines()) == 1
    usage = subprocess.run([sys.executable, "scripts/make_table.py", "--help"],
                           capture_output=True, text=True)
    assert usage.returncode == 0 and "results.json" in usage.stdout


class _WritesAFileWhenUnpickled:
    def __init__(self, target: str) -> None:
        self.target = target

    def __reduce__(self):
        return (open, (self.target, "w"))


def test_eval_refuses_a_checkpoint_that_would_run_code(tmp_path):
    import torch

    target = tmp_path / "pwned.txt"
    evil = tmp_path / "evil.pt"
    torch.save({"policy_type": "ldp", "payload": _WritesAFileWhenUnpickled(str(target))}, evil)
    out = subprocess.run([sys.executable, "scripts/eval.py", "--policy", str(evil),
                          "--num-configs", "1", "--seeds", "0", "--out", str(tmp_path / "e")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 2, out.stderr[-2000:]
    assert not target.exists()
    assert "Traceback" not in out.stderr
    error = out.stderr.strip().splitlines()[-1]
    assert str(evil) in error and "could run code" in error

    truncated = tmp_path / "truncated.pt"
    torch.save({"policy_type": "ldp", "model": {"w": torch.zeros(1000)}}, truncated)
    truncated.write_bytes(truncated.read_bytes()[:300])
    out = subprocess.run([sys.executable, "scripts/eval.py", "--policy", str(truncated),
                          "--num-configs", "1", "--seeds", "0", "--out", str(tmp_path / "t")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "corrupt or truncated" in out.stderr and str(truncated) in out.stderr


def test_failure_modes_classify_each_trial_once():
    from fmb_tasks.report import FAILURE_MODES, failure_modes, failure_table

    base = dict(split="in_domain", seed=0, success=False, spill_fraction=0.0,
                max_tilt_deg=3.0, grasped=True, placed=True)
    records = [
        {**base, "config_index": 0, "success": True},
        {**base, "config_index": 1, "grasped": False, "placed": False, "max_tilt_deg": 88.0},
        {**base, "config_index": 2, "grasped": False, "placed": False},
        {**base, "config_index": 3, "placed": False},
        {**base, "config_index": 4, "spill_fraction": 0.2},
        {**base, "config_index": 5},
    ]
    table = failure_modes(records)
    assert list(table["in_domain"].values()) == [1, 1, 1, 1, 1, 1]
    assert list(table["in_domain"]) == list(FAILURE_MODES)
    assert "| in_domain | 6 | 1 | 1 | 1 | 1 | 1 | 1 |" in failure_table(table)


def test_failed_trials_keep_frames_and_make_a_contact_sheet(tmp_path):
    import cv2

    from fmb_tasks.contact_sheet import THUMBNAIL_SIZE, snapshot_steps

    assert snapshot_steps(300, 4) == (0, 100, 199, 299) and snapshot_steps(300, 0) == ()
    from fmb_tasks.evaluation import _WORKER_ENV

    settings = EvalSettings(policy="random", splits=("in_domain",), num_configs=1, seeds=(0,),
                            fluid=False, max_steps=40, obs_mode="rgbd", camera_size=32)
    result = evaluate(settings, tmp_path / "eval", make_policy, videos_per_split=0,
                      failure_frames=3)
    # One worker runs in this process: its env has the requested camera resolution.
    sensor = _WORKER_ENV["env"].unwrapped._sensors["front_camera"]
    assert (sensor.config.width, sensor.config.height) == (32, 32)
    (episode,) = result["episodes"]
    assert not episode["success"]  # random actions for 40 steps cannot carry the cup
    strip = cv2.imread(episode["frames"])
    assert strip.shape[1] == 3 * THUMBNAIL_SIZE and strip.std() > 0  # a real render
    sheet = tmp_path / "sheet.png"
    out = subprocess.run([sys.executable, "scripts/failure_report.py",
                          str(tmp_path / "eval" / "episodes.jsonl"), "--contact-sheet",
                          str(sheet)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "1 of 1 failed trials" in out.stdout
    image = cv2.imread(str(sheet))
    assert image.shape[0] > strip.shape[0] and image.shape[1] == strip.shape[1]
    # The evaluation's --out folder works as well as its log.
    by_folder = subprocess.run([sys.executable, "scripts/failure_report.py",
                                str(tmp_path / "eval")], capture_output=True, text=True,
                               timeout=300)
    assert by_folder.returncode == 0 and "| in_domain | 1 | 0 |" in by_folder.stdout
