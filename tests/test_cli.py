"""Every script answers a bad argument with one line naming the problem and a non-zero exit,
never a Python traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest

BAD_CALLS = {
    "generate_demos.py": ["--obs-mode", "rgb"],
    "dataset_info.py": ["/nonexistent/dataset"],
    "eval.py": ["--policy", "no-such-policy", "--num-configs", "1"],
    "train_vae.py": ["cpu", "--data", "/nonexistent"],
    "train_ldp.py": ["proprio", "--data", "/nonexistent", "--vae", "/nonexistent.pt"],
    "train_dp.py": ["cpu", "--data", "/nonexistent"],
    "train_keyframe.py": ["--data", "/nonexistent"],
    "make_hierarchical.py": ["--keyframe", "/x.pt", "--low-level", "/y.pt", "--out", "/z.pt"],
    "main_job.py": ["--splits", "test"],
    "export_policy.py": ["--checkpoint", "/nonexistent.pt", "--out", "/tmp/fmb-x"],
}


@pytest.mark.parametrize("script", sorted(BAD_CALLS))
def test_bad_arguments_give_one_line_and_no_traceback(script: str) -> None:
    out = subprocess.run([sys.executable, f"scripts/{script}", *BAD_CALLS[script]],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode != 0, out.stdout[-500:]
    assert "Traceback" not in out.stderr, out.stderr[-2000:]
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith(f"{script}: error: "), last


def test_main_job_names_the_rebuild_command_for_a_missing_or_corrupt_model(tmp_path) -> None:
    corrupt = tmp_path / "model"
    corrupt.mkdir()
    (corrupt / "config.json").write_text("{not json")
    for model in (tmp_path / "missing", corrupt):
        out = subprocess.run([sys.executable, "scripts/main_job.py", "--model", str(model),
                              "--out", str(tmp_path / "out")],
                             capture_output=True, text=True, timeout=300)
        assert out.returncode != 0 and "Traceback" not in out.stderr, out.stderr[-2000:]
        last = out.stderr.strip().splitlines()[-1]
        assert last.startswith("main_job.py: error: the shipped model") , last
        assert "bash scripts/build_model.sh" in last


def test_train_keyframe_names_the_valid_rotation_heads() -> None:
    out = subprocess.run([sys.executable, "scripts/train_keyframe.py", "--data", "/nonexistent",
                          "--rotation-head", "euler"], capture_output=True, text=True, timeout=300)
    assert out.returncode != 0 and "Traceback" not in out.stderr, out.stderr[-2000:]
    last = out.stderr.strip().splitlines()[-1]
    assert "unknown rotation_head 'euler'; valid: rot6d, bins" in last, last
