"""The LeRobot v3.0 export of demos: file layout, frames, indices, tasks and stats against the
demos it came from, written as small synthetic demos in the layout of
``fmb_tasks.datagen.recording.write_trajectory``; LeRobot's own loader where it is installed."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest
from PIL import Image

from fmb_tasks import export_lerobot
from fmb_tasks.export_lerobot import export

FRONT, WRIST = (16, 16, 3), (12, 20, 3)  # non-square wrist: height and width stay apart
POUR = "carry the cup of beer to the coaster without spilling"
SHELF = "bring the mug to the shelf"


def _write_demo(path: Path, episodes: list[tuple[int, str]], seed: int,
                images: bool = True) -> dict[str, dict[str, np.ndarray]]:
    """A trajectory file as recording.write_trajectory writes it (several traj_N groups, as
    after ManiSkill's merge); returns each episode's arrays."""
    rng = np.random.default_rng(seed)
    written, metas = {}, []
    with h5py.File(path, "w") as f:
        for episode_id, (steps, instruction) in enumerate(episodes):
            n = steps + 1
            obs = {"agent": {"qpos": rng.normal(size=(n, 9)).astype(np.float32),
                             "qvel": rng.normal(size=(n, 9)).astype(np.float32)},
                   "extra": {"tcp_pose": rng.normal(size=(n, 7)).astype(np.float32),
                             "goal_pos": rng.normal(size=(n, 3)).astype(np.float32),
                             "is_grasped": rng.random(n) > 0.5,
                             "instruction_tokens": np.ones((n, 8), np.int64)}}
            if images:
                obs["sensor_data"] = {
                    camera: {"rgb": rng.integers(0, 256, (n, *shape), dtype=np.uint8),
                             "depth": rng.integers(0, 3000, (n, *shape[:2], 1),
                                                   dtype=np.int16)}
                    for camera, shape in (("front_camera", FRONT), ("hand_camera", WRIST))}
            group = f.create_group(f"traj_{episode_id}")
            _tree(group.create_group("obs"), obs)
            arrays = {"actions": rng.normal(size=(steps, 8)).astype(np.float32),
                      "rewards": rng.random(steps).astype(np.float32),
                      "success": np.arange(steps) >= steps - 2,
                      "terminated": np.zeros(steps, bool), "truncated": np.zeros(steps, bool)}
            _tree(group, arrays)
            _tree(group.create_group("env_states"),
                  {"actors": {"cup": rng.normal(size=(n, 13)).astype(np.float32)}})
            written[f"traj_{episode_id}"] = {**arrays, "obs": obs}
            metas.append({"episode_id": episode_id, "episode_seed": seed + episode_id,
                          "control_mode": "pd_joint_pos", "elapsed_steps": steps,
                          "success": True,
                          "fmb": {"instruction": instruction, "split": "train"}})
    env_info = {"env_id": "FMB-CupTransport-v1", "max_episode_steps": 400,
                "env_kwargs": {"control_mode": "pd_joint_pos", "obs_mode": "rgbd"}}
    path.with_suffix(".json").write_text(json.dumps(
        {"env_info": env_info, "source_type": "motionplanning", "source_desc": "test",
         "episodes": metas}))
    return written


def _tree(group: h5py.Group, data: dict) -> None:
    for key, value in data.items():
        if isinstance(value, dict):
            _tree(group.create_group(key), value)
        else:
            group.create_dataset(key, data=value)


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> tuple[Path, list[tuple[str, dict]]]:
    """Two files, three episodes (two share an instruction), in export order; a sub-folder
    copy and an .h5 without its .json that the export must leave out."""
    folder = tmp_path_factory.mktemp("demos")
    merged = _write_demo(folder / "a_trajectory.h5", [(7, POUR), (5, SHELF)], seed=1)
    single = _write_demo(folder / "b_other.h5", [(4, POUR)], seed=2)
    (folder / "episodes").mkdir()
    _write_demo(folder / "episodes" / "ep_00000.h5", [(3, "a copy")], seed=3)
    (folder / "stray.h5").write_bytes(b"")
    order = [("a_trajectory.h5:traj_0", merged["traj_0"]),
             ("a_trajectory.h5:traj_1", merged["traj_1"]), ("b_other.h5:traj_0", single["traj_0"])]
    return folder, order


@pytest.fixture(scope="module")
def exported(demos, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lerobot") / "fmb"
    export(demos[0], out, progress=False)
    return out


def _decode(cell: dict) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(cell["bytes"])).convert("RGB"))


def test_info_json_describes_a_v3_dataset(exported) -> None:
    info = json.loads((exported / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 20
    assert info["total_episodes"] == 3 and info["total_frames"] == 7 + 5 + 4
    assert info["total_tasks"] == 2 and info["splits"] == {"train": "0:3"}
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] is None and info["chunks_size"] == 1000
    feats = info["features"]
    assert list(feats)[-5:] == ["timestamp", "frame_index", "episode_index", "index",
                                "task_index"]
    assert feats["observation.state"]["shape"] == [16]
    assert feats["observation.state"]["names"][:1] == ["panda_joint1"]
    assert feats["observation.state"]["names"][-7:] == ["tcp_x", "tcp_y", "tcp_z", "tcp_qw",
                                                        "tcp_qx", "tcp_qy", "tcp_qz"]
    assert feats["action"] == {"dtype": "float32", "shape": [8],
                               "names": [f"panda_joint{i}" for i in range(1, 8)] + ["gripper"]}
    assert feats["observation.images.front"] == {"dtype": "image", "shape": list(FRONT),
                                                 "names": ["height", "width", "channels"]}
    assert feats["observation.images.wrist"]["shape"] == list(WRIST)
    assert feats["next.done"]["dtype"] == "bool"


def test_frames_carry_the_demos_observations_actions_and_indices(exported, demos) -> None:
    table = pq.read_table(exported / "data" / "chunk-000" / "file-000.parquet")
    info = json.loads((exported / "meta" / "info.json").read_text())
    assert table.column_names == list(info["features"])
    rows = table.to_pydict()
    assert rows["index"] == list(range(16))
    start = 0
    for episode_index, (_, episode) in enumerate(demos[1]):
        steps = len(episode["actions"])
        frames = slice(start, start + steps)
        assert rows["episode_index"][frames] == [episode_index] * steps
        assert rows["frame_index"][frames] == list(range(steps))
        np.testing.assert_allclose(rows["timestamp"][frames], np.arange(steps) / 20, atol=1e-6)
        obs = episode["obs"]
        # Frame t: observation t and the action chosen from it; the last observation is left
        # out.
        state = np.concatenate([obs["agent"]["qpos"], obs["extra"]["tcp_pose"]], 1)[:steps]
        np.testing.assert_array_equal(np.array(rows["observation.state"][frames],
                                               np.float32), state)
        np.testing.assert_array_equal(np.array(rows["observation.goal_pos"][frames],
                                               np.float32), obs["extra"]["goal_pos"][:steps])
        np.testing.assert_array_equal(np.array(rows["action"][frames], np.float32),
                                      episode["actions"])
        np.testing.assert_array_equal(np.array(rows["next.reward"][frames], np.float32),
                                      episode["rewards"])
        assert rows["next.success"][frames] == episode["success"].tolist()
        assert rows["next.done"][frames] == [False] * (steps - 1) + [True]
        for name, camera in (("front", "front_camera"), ("wrist", "hand_camera")):
            images = [_decode(c) for c in rows[f"observation.images.{name}"][frames]]
            np.testing.assert_array_equal(np.stack(images),
                                          obs["sensor_data"][camera]["rgb"][:steps])
        start += steps
    # Tasks: the instructions in first-seen order; the third episode repeats the first's.
    tasks = pq.read_table(exported / "meta" / "tasks.parquet").to_pydict()
    assert tasks["__index_level_0__"] == [POUR, SHELF] and tasks["task_index"] == [0, 1]
    assert rows["task_index"] == [0] * 7 + [1] * 5 + [0] * 4


def test_episodes_parquet_points_at_each_episodes_frames(exported, demos) -> None:
    episodes = pq.read_table(exported / "meta" / "episodes" / "chunk-000" /
                             "file-000.parquet").to_pydict()
    assert episodes["episode_index"] == [0, 1, 2]
    assert episodes["length"] == [7, 5, 4]
    assert episodes["tasks"] == [[POUR], [SHELF], [POUR]]
    assert episodes["dataset_from_index"] == [0, 7, 12]
    assert episodes["dataset_to_index"] == [7, 12, 16]
    assert episodes["data/chunk_index"] == [0, 0, 0] and episodes["data/file_index"] == [0, 0, 0]
    assert episodes["fmb/source"] == [source for source, _ in demos[1]]
    assert episodes["fmb/split"] == ["train"] * 3
    # Per-episode stats as LeRobot stores them: the first episode's action mean.
    np.testing.assert_allclose(episodes["stats/action/mean"][0],
                               demos[1][0][1]["actions"].mean(0), rtol=1e-6)
    assert episodes["stats/observation.images.front/count"] == [[7], [5], [4]]


def test_stats_match_the_data(exported, demos) -> None:
    stats = json.loads((exported / "meta" / "stats.json").read_text())
    actions = np.concatenate([episode["actions"] for _, episode in demos[1]]).astype(np.float64)
    got = stats["action"]
    np.testing.assert_allclose(got["mean"], actions.mean(0), rtol=1e-9)
    np.testing.assert_allclose(got["std"], actions.std(0), rtol=1e-9)
    np.testing.assert_allclose(got["min"], actions.min(0))
    np.testing.assert_allclose(got["max"], actions.max(0))
    np.testing.assert_allclose(got["q50"], np.median(actions, 0), rtol=1e-9)
    assert got["count"] == [16]
    assert stats["index"]["max"] == [15.0] and stats["episode_index"]["mean"] == [
        pytest.approx((0 * 7 + 1 * 5 + 2 * 4) / 16)]
    # Images: per channel over every pixel of every frame, scaled to [0, 1], shaped (3, 1, 1).
    pixels = np.concatenate([episode["obs"]["sensor_data"]["hand_camera"]["rgb"][:-1]
                             for _, episode in demos[1]]).reshape(-1, 3) / 255.0
    wrist = stats["observation.images.wrist"]
    assert np.array(wrist["mean"]).shape == (3, 1, 1)
    np.testing.assert_allclose(np.array(wrist["mean"])[:, 0, 0], pixels.mean(0), rtol=1e-9)
    np.testing.assert_allclose(np.array(wrist["std"])[:, 0, 0], pixels.std(0), rtol=1e-9)
    np.testing.assert_allclose(np.array(wrist["min"])[:, 0, 0], pixels.min(0))
    np.testing.assert_allclose(np.array(wrist["max"])[:, 0, 0], pixels.max(0))
    np.testing.assert_allclose(np.array(wrist["q50"])[:, 0, 0],
                               np.quantile(pixels, 0.5, 0, method="inverted_cdf"))


def test_full_data_files_roll_over_to_the_next(demos, tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(export_lerobot, "BYTES_PER_MB", 1)  # every episode overfills a file
    out = tmp_path / "rolled"
    info = export(demos[0], out, progress=False)
    files = sorted(p.relative_to(out).as_posix() for p in (out / "data").rglob("*.parquet"))
    assert files == [f"data/chunk-000/file-00{i}.parquet" for i in range(3)]
    episodes = pq.read_table(out / "meta" / "episodes" / "chunk-000" /
                             "file-000.parquet").to_pydict()
    assert episodes["data/file_index"] == [0, 1, 2]
    for file_index, (start, end) in enumerate(zip(episodes["dataset_from_index"],
                                                  episodes["dataset_to_index"])):
        path = out / info["data_path"].format(chunk_index=0, file_index=file_index)
        assert pq.read_table(path, columns=["index"]).column("index").to_pylist() == list(
            range(start, end))


def test_an_earlier_export_is_replaced_only_when_asked(demos, exported, tmp_path) -> None:
    with pytest.raises(FileExistsError, match="not empty.*--overwrite"):
        export(demos[0], exported, progress=False)
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="no earlier export"):
        export(demos[0], other, overwrite=True, progress=False)
    assert (other / "keep.txt").read_text() == "mine"
    out = tmp_path / "again"
    export(demos[0], out, progress=False)
    (out / "data" / "chunk-000" / "file-000.parquet").unlink()
    export(demos[0], out, overwrite=True, progress=False)
    assert (out / "data" / "chunk-000" / "file-000.parquet").is_file()
    assert not list(tmp_path.glob(".again.*"))


def test_bad_input_is_named_before_any_work(tmp_path) -> None:
    out = tmp_path / "out"
    with pytest.raises(FileNotFoundError, match="does not exist: expected a folder of FMB demo"):
        export(tmp_path / "missing", out, progress=False)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FileNotFoundError, match=r"no demos in .*\.h5 files each with a \.json"):
        export(empty, out, progress=False)
    (empty / "episodes").mkdir()
    _write_demo(empty / "episodes" / "ep_00000.h5", [(3, POUR)], seed=6)
    with pytest.raises(FileNotFoundError, match="pass --demos .*episodes"):
        export(empty, out, progress=False)
    state_only = tmp_path / "state"
    state_only.mkdir()
    with h5py.File(state_only / "t.h5", "w") as f:
        f.create_dataset("traj_0/obs", data=np.zeros((3, 40), np.float32))
        f.create_dataset("traj_0/actions", data=np.zeros((2, 8), np.float32))
    (state_only / "t.json").write_text(json.dumps({"episodes": [{"episode_id": 0}]}))
    with pytest.raises(ValueError, match="t.h5:traj_0 has no obs/agent/qpos"):
        export(state_only, out, progress=False)
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    _write_demo(mixed / "a.h5", [(3, POUR)], seed=4)
    _write_demo(mixed / "b.h5", [(3, POUR)], seed=5, images=False)
    with pytest.raises(ValueError, match="b.h5:traj_0 differs from the first episode"):
        export(mixed, out, progress=False)
    assert not out.exists() and not list(tmp_path.glob(".out.*"))


def test_the_command_reports_a_missing_folder_in_one_line(tmp_path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "fmb_tasks.export_lerobot", "--demos", str(tmp_path / "none"),
         "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert result.stderr.strip().splitlines() == [
        f"export_lerobot.py: error: {tmp_path / 'none'} does not exist: expected a folder of "
        f"FMB demo .h5 files (each with its .json) or one such file"]


def test_lerobot_loads_the_export(exported, demos) -> None:
    lerobot_dataset = pytest.importorskip("lerobot.datasets.lerobot_dataset")
    dataset = lerobot_dataset.LeRobotDataset("fmb/test", root=exported)
    assert len(dataset) == 16 and dataset.num_episodes == 3 and dataset.fps == 20
    item = dataset[7]  # the second episode's first frame
    assert item["task"] == SHELF and int(item["frame_index"]) == 0
    episode = demos[1][1][1]
    np.testing.assert_allclose(item["action"].numpy(), episode["actions"][0])
    front = item["observation.images.front"]
    assert tuple(front.shape) == (3, *FRONT[:2])
    np.testing.assert_allclose(front.permute(1, 2, 0).numpy() * 255,
                               episode["obs"]["sensor_data"]["front_camera"]["rgb"][0],
                               atol=1e-3)
