"""Export FMB demos (ManiSkill trajectory .h5 + .json) as a LeRobotDataset v3.0 folder.

    python -m fmb_tasks.export_lerobot --demos ~/.cache/fmb/data/demos/train-rgbd-64 \\
        --out ~/fmb-lerobot/train-rgbd-64

``--demos`` is a demo .h5 file or a folder: every ``*.h5`` in it with a ``.json`` beside it,
not its sub-folders (a dataset folder's merged ``trajectory.h5``, not the per-episode copies in
``episodes/``; pass ``DIR/episodes`` to read those instead). Frame ``t`` of an episode holds
observation ``t`` and the action chosen from it, so an episode of ``T`` control steps gives
``T`` frames and its final observation (after the last action) is left out, as LeRobot's own
recordings do. Per frame:

- ``observation.state`` (16): the Panda's qpos (7 arm joints, 2 fingers) and the world TCP pose
  (position, quaternion wxyz), from ``obs/agent/qpos`` and ``obs/extra/tcp_pose``;
- ``observation.goal_pos`` (3): the place target the env shows the policy (``obs/extra``);
- ``observation.images.front`` / ``observation.images.wrist``: the RGB of the ``front_camera``
  and ``hand_camera``, stored as PNG images inside the data parquet files (LeRobot's image
  features: no video codec is needed to write or read them). Depth is not exported: LeRobot
  v3.0's image features are RGB;
- ``action``: the recorded env action (``pd_joint_pos``: 7 joint targets and the gripper
  command), so a policy trained on the export drives the FMB env directly;
- ``next.reward``, ``next.success`` and ``next.done`` (the episode's last frame);
- LeRobot's ``timestamp`` (frame / fps), ``frame_index``, ``episode_index``, ``index`` and
  ``task_index``. The task of an episode is its instruction (``fmb.instruction``).

``meta/stats.json`` is exact over all frames: min, max, mean, std (population) and the
quantiles LeRobot keeps (q01 .. q99). Images get per-channel stats of pixels scaled to
[0, 1], shaped (3, 1, 1), from 256-bin histograms (exact for 8-bit pixels; LeRobot samples
frames instead). Per-episode stats go into the episodes parquet as LeRobot writes them.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

CODEBASE_VERSION = "v3.0"
# FMB's control frequency (CupTransportEnv's SimConfig: control_freq=20); used when the demo's
# JSON records no sim_config of its own.
DEFAULT_FPS = 20
ROBOT_TYPE = "panda"
CHUNKS_SIZE = 1000  # files per chunk folder, as LeRobot
DATA_FILE_SIZE_MB = 100
VIDEO_FILE_SIZE_MB = 200
BYTES_PER_MB = 2**20
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
# LeRobot feature name -> ManiSkill sensor name.
CAMERAS = {"front": "front_camera", "wrist": "hand_camera"}
QPOS_NAMES = [f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1",
                                                         "panda_finger_joint2"]
TCP_NAMES = ["tcp_x", "tcp_y", "tcp_z", "tcp_qw", "tcp_qx", "tcp_qy", "tcp_qz"]
STATE_NAMES = QPOS_NAMES + TCP_NAMES
GOAL_NAMES = ["goal_x", "goal_y", "goal_z"]
JOINT_ACTION_NAMES = [f"panda_joint{i}" for i in range(1, 8)] + ["gripper"]
DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
REQUIRED_OBS = ("agent/qpos", "extra/tcp_pose")


@dataclass
class Args:
    demos: Path
    """A demo .h5 file, or a folder of them (each with its .json), as written by
    scripts/generate_demos.py or python -m fmb_tasks.replay."""
    out: Path
    """The LeRobot dataset folder to write; it must not exist or be empty."""
    overwrite: bool = False
    """Replace an earlier export at --out (a folder holding meta/info.json)."""
    data_file_size_mb: int = DATA_FILE_SIZE_MB
    """Start a new data parquet file once one holds this much (an episode is never split)."""


@dataclass
class EpisodeRef:
    path: Path
    key: str
    info: dict[str, Any]
    steps: int

    @property
    def source(self) -> str:
        return f"{self.path.name}:{self.key}"


@dataclass
class Layout:
    """What every episode holds, fixed by the first one."""

    action_dim: int
    control_mode: str
    goal: bool
    cameras: dict[str, tuple[int, int, int]]  # LeRobot camera name -> (H, W, 3)
    fps: int
    env_id: str


def demo_files(demos: Path) -> list[Path]:
    if not demos.exists():
        raise FileNotFoundError(f"{demos} does not exist: expected a folder of FMB demo .h5 "
                                f"files (each with its .json) or one such file")
    if demos.is_file():
        if demos.suffix != ".h5" or not demos.with_suffix(".json").is_file():
            raise FileNotFoundError(f"{demos} is not a demo .h5 file with its .json beside it")
        return [demos]
    files = sorted(p for p in demos.glob("*.h5") if p.with_suffix(".json").is_file())
    if not files:
        # A run stopped before the merge has its demos in episodes/ only.
        hint = (f"; its episodes/ folder has some: pass --demos {demos / 'episodes'}"
                if any((demos / "episodes").glob("*.h5")) else "")
        raise FileNotFoundError(f"no demos in {demos}: expected *.h5 files each with a .json "
                                f"beside it (a dataset folder of scripts/generate_demos.py)"
                                f"{hint}")
    return files


def _fps(env_info: dict[str, Any]) -> int:
    sim_config = env_info.get("env_kwargs", {}).get("sim_config") or {}
    return int(sim_config.get("control_freq", DEFAULT_FPS))


def _episode_layout(group: Any, meta: dict[str, Any], source: str) -> Layout:
    import h5py

    obs = group.get("obs")
    if not isinstance(obs, h5py.Group) or any(k not in obs for k in REQUIRED_OBS):
        raise ValueError(f"{source} has no {' and '.join('obs/' + k for k in REQUIRED_OBS)}: "
                         f"record or replay the demos with dict observations "
                         f"(python -m fmb_tasks.replay -o rgbd ...)")
    cameras = {}
    sensors = obs.get("sensor_data", {})
    for name, sensor in CAMERAS.items():
        if sensor in sensors and "rgb" in sensors[sensor]:
            shape = tuple(int(n) for n in sensors[sensor]["rgb"].shape[1:])
            if len(shape) != 3 or shape[2] != 3:
                raise ValueError(f"{source}: {sensor}/rgb has frames of shape {shape}, "
                                 f"expected (height, width, 3)")
            cameras[name] = shape
    env_info = meta.get("env_info", {})
    return Layout(action_dim=int(group["actions"].shape[1]),
                  control_mode=str(env_info.get("env_kwargs", {}).get("control_mode", "")),
                  goal="goal_pos" in obs["extra"], cameras=cameras, fps=_fps(env_info),
                  env_id=str(env_info.get("env_id", "")))


def scan(files: list[Path]) -> tuple[list[EpisodeRef], Layout]:
    """Every episode of ``files`` and their common layout, from the files' headers alone;
    a missing dataset or an episode that differs from the first one is an error naming it."""
    import h5py

    refs: list[EpisodeRef] = []
    layout: Layout | None = None
    for path in files:
        meta_path = path.with_suffix(".json")
        try:
            meta = json.loads(meta_path.read_text())
        except json.JSONDecodeError as error:
            raise ValueError(f"{meta_path} is not valid JSON ({error})") from None
        try:
            f = h5py.File(path, "r")
        except OSError as error:
            raise OSError(f"{path} is not a readable HDF5 file ({error})") from None
        with f:
            for info in meta.get("episodes", []):
                key = f"traj_{info['episode_id']}"
                source = f"{path}:{key}"
                if key not in f:
                    raise ValueError(f"{source}: listed in {meta_path.name} but not in the .h5")
                group = f[key]
                if "actions" not in group:
                    raise ValueError(f"{source} has no actions")
                found = _episode_layout(group, meta, source)
                layout = layout or found
                if found != layout:
                    raise ValueError(f"{source} differs from the first episode: {found} vs "
                                     f"{layout}; export demos of one obs mode, camera size and "
                                     f"control mode together")
                steps = int(group["actions"].shape[0])
                if steps < 1:
                    raise ValueError(f"{source} has no steps")
                refs.append(EpisodeRef(path, key, info, steps))
    if layout is None:
        raise ValueError(f"no episodes listed in the .json files of {[str(p) for p in files]}")
    return refs, layout


def features(layout: Layout) -> dict[str, dict[str, Any]]:
    """info.json's features, LeRobot's defaults last (as LeRobotDataset.create orders them)."""
    action_names = (JOINT_ACTION_NAMES if layout.control_mode == "pd_joint_pos"
                    and layout.action_dim == len(JOINT_ACTION_NAMES)
                    else [f"action_{i}" for i in range(layout.action_dim)])
    feats: dict[str, dict[str, Any]] = {
        "observation.state": {"dtype": "float32", "shape": [len(STATE_NAMES)],
                              "names": STATE_NAMES},
    }
    if layout.goal:
        feats["observation.goal_pos"] = {"dtype": "float32", "shape": [3], "names": GOAL_NAMES}
    for name, shape in layout.cameras.items():
        feats[f"observation.images.{name}"] = {"dtype": "image", "shape": list(shape),
                                               "names": ["height", "width", "channels"]}
    feats["action"] = {"dtype": "float32", "shape": [layout.action_dim], "names": action_names}
    feats["next.reward"] = {"dtype": "float32", "shape": [1], "names": None}
    feats["next.success"] = {"dtype": "bool", "shape": [1], "names": None}
    feats["next.done"] = {"dtype": "bool", "shape": [1], "names": None}
    return {**feats, **DEFAULT_FEATURES}


def instruction(ref: EpisodeRef, layout: Layout) -> str:
    """The episode's task string: its instruction, else the env id (demos from elsewhere)."""
    text = (ref.info.get("fmb") or {}).get("instruction")
    return str(text) if text else (layout.env_id or "FMB-CupTransport")


# ---------------------------------------------------------------------------- statistics --

def numeric_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot's stats of a (N, D) array over its frames (each stat of shape (D,)); min and
    max keep the data's dtype (bool, int), as LeRobot stores them."""
    flat = values.reshape(len(values), -1)
    data = flat.astype(np.float64)
    stats = {"min": flat.min(0), "max": flat.max(0), "mean": data.mean(0), "std": data.std(0),
             "count": np.array([len(data)])}
    for q, value in zip(QUANTILES, np.quantile(data, QUANTILES, axis=0)):
        stats[_quantile_key(q)] = value
    return stats


def _quantile_key(q: float) -> str:
    return f"q{int(round(q * 100)):02d}"


def pixel_histogram(frames: np.ndarray) -> np.ndarray:
    """(3, 256) counts of the pixel values of (N, H, W, 3) uint8 frames, per channel."""
    flat = frames.reshape(-1, frames.shape[-1])
    return np.stack([np.bincount(flat[:, c], minlength=256) for c in range(flat.shape[1])])


def image_stats(histogram: np.ndarray, frames: int) -> dict[str, np.ndarray]:
    """Per-channel stats, (3, 1, 1) each, of pixels scaled to [0, 1], from their histogram.
    A quantile is the smallest value whose cumulative share reaches it."""
    levels = np.arange(histogram.shape[1], dtype=np.float64) / 255.0
    total = histogram.sum(1, keepdims=True).astype(np.float64)
    mean = (histogram * levels).sum(1, keepdims=True) / total
    var = (histogram * (levels - mean) ** 2).sum(1) / total[:, 0]
    seen = histogram > 0
    cumulative = histogram.cumsum(1) / total
    stats = {"min": levels[seen.argmax(1)], "max": levels[255 - seen[:, ::-1].argmax(1)],
             "mean": mean[:, 0], "std": np.sqrt(var),
             **{_quantile_key(q): levels[(cumulative >= q - 1e-12).argmax(1)]
                for q in QUANTILES}}
    stats = {k: v.reshape(-1, 1, 1) for k, v in stats.items()}
    # LeRobot's order: count after std, then the quantiles.
    return {**{k: stats[k] for k in ("min", "max", "mean", "std")},
            "count": np.array([frames]), **{k: stats[k] for k in stats if k.startswith("q")}}


def _stat_lists(stats: dict[str, np.ndarray]) -> dict[str, Any]:
    return {k: np.asarray(v).tolist() for k, v in stats.items()}


# ----------------------------------------------------------------------------- episodes --

def _png(frame: np.ndarray) -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(frame).save(buffer, format="PNG")
    return buffer.getvalue()


def read_episode(ref: EpisodeRef, layout: Layout) -> dict[str, np.ndarray]:
    """The frames of one episode: (T, ...) arrays keyed by feature, images as uint8."""
    import h5py

    steps = ref.steps
    with h5py.File(ref.path, "r") as f:
        group = f[ref.key]
        obs = group["obs"]
        qpos = np.asarray(obs["agent"]["qpos"][:steps], np.float32)
        tcp = np.asarray(obs["extra"]["tcp_pose"][:steps], np.float32)
        if len(qpos) != steps or len(tcp) != steps:
            raise ValueError(f"{ref.path}:{ref.key} has fewer observations than its {steps} "
                             f"actions")
        frames: dict[str, np.ndarray] = {
            "observation.state": np.concatenate([qpos, tcp], axis=1)}
        if layout.goal:
            frames["observation.goal_pos"] = np.asarray(obs["extra"]["goal_pos"][:steps],
                                                        np.float32)
        for name in layout.cameras:
            frames[f"observation.images.{name}"] = np.asarray(
                obs["sensor_data"][CAMERAS[name]]["rgb"][:steps], np.uint8)
        frames["action"] = np.asarray(group["actions"][:], np.float32)
        rewards = group["rewards"][:] if "rewards" in group else np.zeros(steps)
        success = group["success"][:] if "success" in group else np.zeros(steps, bool)
        frames["next.reward"] = np.asarray(rewards, np.float32).reshape(steps)
        frames["next.success"] = np.asarray(success, bool).reshape(steps)
    done = np.zeros(steps, bool)
    done[-1] = True
    frames["next.done"] = done
    return frames


class DataWriter:
    """data/chunk-CCC/file-FFF.parquet files, a new one once the current one is full."""

    def __init__(self, root: Path, schema: Any, file_size_mb: int) -> None:
        self.root, self.schema = root, schema
        self.limit = file_size_mb * BYTES_PER_MB
        self.chunk, self.file, self.size = 0, 0, 0
        self.writer: Any = None

    def write(self, table: Any) -> tuple[int, int]:
        """Write one episode's table; returns the (chunk, file) it went into."""
        import pyarrow.parquet as pq

        if self.writer is not None and self.size + table.nbytes > self.limit:
            self.close()
            self.file += 1
            if self.file == CHUNKS_SIZE:
                self.chunk, self.file = self.chunk + 1, 0
        if self.writer is None:
            path = self.root / DATA_PATH.format(chunk_index=self.chunk, file_index=self.file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(path, self.schema, compression="snappy")
            self.size = 0
        self.writer.write_table(table)
        self.size += table.nbytes
        return self.chunk, self.file

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def _arrow_type(feature: dict[str, Any]) -> Any:
    import pyarrow as pa

    if feature["dtype"] == "image":
        return pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    value = pa.from_numpy_dtype(np.dtype(feature["dtype"]))
    return value if feature["shape"] == [1] else pa.list_(value, feature["shape"][0])


def _hf_feature(feature: dict[str, Any]) -> dict[str, Any]:
    """The ``datasets`` feature LeRobot builds for ``feature`` (get_hf_features_from_features),
    as ``datasets`` serializes it into a parquet file's schema metadata."""
    if feature["dtype"] == "image":
        return {"_type": "Image"}
    value = {"dtype": feature["dtype"], "_type": "Value"}
    if feature["shape"] == [1]:
        return value
    return {"feature": value, "length": feature["shape"][0], "_type": "List"}


def data_schema(feats: dict[str, dict[str, Any]]) -> Any:
    import pyarrow as pa

    fields = [pa.field(k, _arrow_type(ft)) for k, ft in feats.items()]
    hf = {"info": {"features": {k: _hf_feature(ft) for k, ft in feats.items()}}}
    return pa.schema(fields, metadata={"huggingface": json.dumps(hf)})


def episode_table(frames: dict[str, np.ndarray], feats: dict[str, dict[str, Any]],
                  schema: Any) -> Any:
    import pyarrow as pa

    columns = []
    for key, ft in feats.items():
        values = frames[key]
        if ft["dtype"] == "image":
            column = pa.array([{"bytes": _png(frame), "path": None} for frame in values],
                              type=schema.field(key).type)
        elif ft["shape"] == [1]:
            column = pa.array(values.reshape(-1), type=schema.field(key).type)
        else:
            column = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)),
                                                       ft["shape"][0])
        columns.append(column)
    return pa.Table.from_arrays(columns, schema=schema)


def _tasks_table(tasks: list[str]) -> Any:
    """meta/tasks.parquet as pandas writes LeRobot's DataFrame (task strings as its index),
    so ``pandas.read_parquet`` gives it back with the tasks as the index."""
    import pyarrow as pa

    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    schema = pa.schema([("task_index", pa.int64()), ("__index_level_0__", pa.string())],
                       metadata={"pandas": json.dumps(pandas_meta)})
    return pa.table({"task_index": list(range(len(tasks))), "__index_level_0__": tasks},
                    schema=schema)


# ------------------------------------------------------------------------------- export --

def _check_out(out: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"--out {out} is a file; expected a folder to write the "
                              f"LeRobot dataset into")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise FileExistsError(f"--out {out} is not empty; choose a new folder or pass "
                                  f"--overwrite to replace an earlier export")
        if not (out / "meta" / "info.json").is_file():
            raise FileExistsError(f"--out {out} is not empty and holds no earlier export "
                                  f"(no meta/info.json); --overwrite replaces only an export")


def export(demos: Path, out: Path, overwrite: bool = False,
           data_file_size_mb: int = DATA_FILE_SIZE_MB, progress: bool = True) -> dict[str, Any]:
    """Write the LeRobot dataset; returns its info.json. The folder appears complete or not
    at all: it is written under a temporary name beside ``out`` and renamed at the end."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from tqdm import tqdm

    if data_file_size_mb < 1:
        raise ValueError(f"--data-file-size-mb must be >= 1, got {data_file_size_mb}")
    out = Path(out)
    _check_out(out, overwrite)
    refs, layout = scan(demo_files(Path(demos)))
    feats = features(layout)
    schema = data_schema(feats)
    tmp = out.parent / f".{out.name}.partial"
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "meta").mkdir(parents=True)

    tasks: dict[str, int] = {}
    columns: dict[str, list[np.ndarray]] = {k: [] for k, ft in feats.items()
                                            if ft["dtype"] != "image"}
    histograms = {k: np.zeros((3, 256), np.int64) for k, ft in feats.items()
                  if ft["dtype"] == "image"}
    episodes: list[dict[str, Any]] = []
    writer = DataWriter(tmp, schema, data_file_size_mb)
    total = 0
    try:
        for episode_index, ref in enumerate(tqdm(refs, desc="export", unit="episode",
                                                 disable=not progress, file=sys.stderr)):
            task = instruction(ref, layout)
            task_index = tasks.setdefault(task, len(tasks))
            frames = read_episode(ref, layout)
            steps = ref.steps
            frame_index = np.arange(steps, dtype=np.int64)
            frames.update(timestamp=(frame_index / layout.fps).astype(np.float32),
                          frame_index=frame_index,
                          episode_index=np.full(steps, episode_index, np.int64),
                          index=np.arange(total, total + steps, dtype=np.int64),
                          task_index=np.full(steps, task_index, np.int64))
            chunk, file = writer.write(episode_table(frames, feats, schema))
            stats = {}
            for key, ft in feats.items():
                if ft["dtype"] == "image":
                    histogram = pixel_histogram(frames[key])
                    histograms[key] += histogram
                    stats[key] = image_stats(histogram, steps)
                else:
                    columns[key].append(frames[key])
                    stats[key] = numeric_stats(frames[key])
            fmb = ref.info.get("fmb") or {}
            episodes.append({
                "episode_index": episode_index, "tasks": [task], "length": steps,
                "data/chunk_index": chunk, "data/file_index": file,
                "dataset_from_index": total, "dataset_to_index": total + steps,
                **{f"stats/{k}/{s}": v for k, st in stats.items()
                   for s, v in _stat_lists(st).items()},
                "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                "fmb/source": ref.source, "fmb/split": str(fmb.get("split", "")),
                "fmb/episode_seed": int(ref.info.get("episode_seed", -1)),
                "fmb/success": bool(ref.info.get("success", frames["next.success"][-1])),
            })
            total += steps
    finally:
        writer.close()

    stats = {k: image_stats(histograms[k], total) if k in histograms
             else numeric_stats(np.concatenate(columns[k])) for k in feats}
    episodes_path = tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
    episodes_path.parent.mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(episodes), episodes_path, compression="snappy")
    pq.write_table(_tasks_table(list(tasks)), tmp / "meta" / "tasks.parquet")
    info = {
        "codebase_version": CODEBASE_VERSION, "robot_type": ROBOT_TYPE,
        "total_episodes": len(episodes), "total_frames": total, "total_tasks": len(tasks),
        "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": data_file_size_mb,
        "video_files_size_in_mb": VIDEO_FILE_SIZE_MB, "fps": layout.fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": DATA_PATH, "video_path": None, "features": feats,
    }
    _write_json(tmp / "meta" / "info.json", info)
    _write_json(tmp / "meta" / "stats.json", {k: _stat_lists(v) for k, v in stats.items()})
    old = out.parent / f".{out.name}.old"
    if out.exists():
        os.replace(out, old)
    os.replace(tmp, out)
    if old.exists():
        shutil.rmtree(old)
    return info


def _write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=4, ensure_ascii=False))


def _size_mb(folder: Path) -> float:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()) / BYTES_PER_MB


def main(args: Args) -> None:
    info = export(args.demos, args.out, args.overwrite, args.data_file_size_mb)
    cameras = [k for k, ft in info["features"].items() if ft["dtype"] == "image"]
    print(f"wrote {info['total_episodes']} episodes, {info['total_frames']} frames, "
          f"{info['total_tasks']} tasks, cameras {cameras or 'none'} at {info['fps']} fps to "
          f"{args.out} ({_size_mb(Path(args.out)):.1f} MB)")


if __name__ == "__main__":
    from fmb_tasks import cli

    cli.run(main, Args)
