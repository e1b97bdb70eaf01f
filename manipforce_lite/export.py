"""Export of a kit training store as a LeRobot dataset (format v3.0), F/T windows included.

Layout written (one chunk, one file per kind, every episode concatenated, as LeRobot does):

    meta/info.json                        codebase_version "v3.0", fps, features, path templates
    meta/stats.json                       per feature: min, max, mean, std, count and the
                                          quantiles q01, q10, q50, q90, q99 over every frame
                                          (images per channel, (3, 1, 1) in [0, 1], over up to
                                          ``IMAGE_STATS_FRAMES`` frames of each episode)
    meta/tasks.parquet                    the task's text as the index -> task_index 0
    meta/episodes/chunk-000/file-000.parquet
                                          per episode: length, its rows (dataset_from_index,
                                          dataset_to_index), its chunk and file in each kind
                                          (data, videos, this file), its span in each video, and
                                          its own stats (``stats/<feature>/<stat>``)
    data/chunk-000/file-000.parquet       one row per frame (below)
    videos/observation.images.<camera>/chunk-000/file-000.mp4
                                          H.264 (yuv420p), frame k of an episode at k / fps, a
                                          keyframe every ``keyframe_every`` frames (by default
                                          every frame: a random read decodes only its own)
    ft/chunk-000/file-000.parquet         the kit's addition: the whole F/T stream at its
                                          native rate (episode_index, time_s, ft), for windows
                                          of another rate or length than the exported one

A frame is every image frame that has an action (all but each episode's last). Its row holds
``observation.state`` (TCP position and rotation_6d, 9), ``observation.environment_state`` (the
F/T window ending at the frame, T_ft x 6 flattened sample-major to T_ft * 6, N and Nm, sensor
frame, gravity-compensated: exactly the kit's :func:`~manipforce_lite.windowing.select_ft` at
``ft_rate_hz`` and ``ft_window_s``; the name under which LeRobot's diffusion and ACT policies
condition on a vector besides the state and the images, and flat because LeRobot's dataset
tools cannot split or merge a 2-D feature) with its padding flags ``observation.ft_padded``
(T_ft, 1.0 where padded: a float, since LeRobot's normalizer takes every input feature, and not
``*_is_pad``, the name LeRobot gives the masks it builds itself for ``delta_timestamps``),
``action`` (the step of the demonstrator's commanded target, the kit's default; 10: position,
rotation_6d, width), ``action.tracked`` (the
tracked TCP's step), ``observation.time_s`` (the frame's own time on the episode's clock;
``timestamp`` is frame_index / fps, as LeRobot indexes its videos) and LeRobot's
``frame_index``, ``episode_index``, ``index``, ``task_index``.

Needs the ``lerobot`` extra (pyarrow, av); no torch beyond the kit's, no torchvision.
``benchmarks/lerobot_check.py`` runs LeRobot's own loading, splitting, merging and training on
an export, in an environment of its own.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .files import DIR_MODE, write_json_atomic
from .hardware import FT_NATIVE_RATE_HZ
from .recording import RecordingStore
from .windowing import EpisodeArrays, WindowSpec, select_ft

__all__ = ["export_lerobot", "feature_stats", "read_observation", "read_video", "store_to_export", "built_beside",
           "CAMERAS", "KEYFRAME_EVERY", "QUANTILES"]

CAMERAS = ("cam_wide", "cam_close")
# Every frame a keyframe: a random read decodes one frame. 60 random frames of one camera of the quick gear
# export through LeRobot's torchcodec decoder: 0.04 s, against 0.05-0.08 s with LeRobot's own GOP of 2 and
# 0.22-0.33 s with x264's default of 250 (benchmarks/lerobot_check.py); the videos are 7.6 MB against 5.5
# and 1.0 MB.
KEYFRAME_EVERY = 1
IMAGE_STATS_FRAMES = 100  # frames per episode and camera the image stats are computed on (evenly spaced)
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}  # the stats LeRobot normalizes by
_CHUNK = "chunk-000/file-000"
_NUMERIC = ("observation.state", "observation.environment_state", "observation.ft_padded", "action",
            "action.tracked", "observation.time_s", "timestamp", "frame_index", "episode_index", "index", "task_index")


def store_to_export(store: RecordingStore | str | Path, out: str | Path) -> tuple[RecordingStore, Path]:
    """The store (opened where given as a path) and the export's path, checked: FileExistsError
    where ``out`` exists, ValueError naming the store where it holds no episodes."""
    store = store if isinstance(store, RecordingStore) else RecordingStore.open(store)
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out} exists; export into a new path")
    if not len(store):
        raise ValueError(f"{store.path}: no episodes to export")
    return store, out


@contextmanager
def built_beside(out: Path) -> Iterator[Path]:
    """A new folder beside ``out`` to write an export into, renamed to ``out`` when the block
    ends and removed when it raises, so a failure leaves no half export."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}."))
    try:
        os.chmod(tmp, DIR_MODE)  # mkdtemp's 0700 would hide the export from everyone else
        yield tmp
        if out.exists():  # made while this export was written: a rename would replace an empty folder silently
            raise FileExistsError(f"{out} appeared while the export was written; it is left as it was")
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _video_key(camera: str) -> str:
    return f"observation.images.{camera}"


def export_lerobot(store: RecordingStore | str | Path, out_dir: str | Path, *, ft_rate_hz: float = FT_NATIVE_RATE_HZ,
                   ft_window_s: float | None = None, fps: int = 30, task_text: str | None = None,
                   keyframe_every: int = KEYFRAME_EVERY) -> Path:
    """Write ``store``'s episodes (a training store, processing.TRAINING_SCHEMA) as a LeRobot
    v3.0 dataset in ``out_dir`` (see the module docstring); returns ``out_dir``. The folder is
    built beside ``out_dir`` and renamed into place, so a failure leaves no half dataset;
    ``out_dir`` must not exist yet."""
    store, out = store_to_export(store, out_dir)
    if keyframe_every < 1:
        raise ValueError(f"keyframe_every must be at least 1 frame, got {keyframe_every}")
    spec = WindowSpec(ft_rate_hz=ft_rate_hz, ft_window_s=ft_window_s)
    task_name = store.meta(0).get("task", "manipulation")
    with built_beside(out) as folder:
        dataset = _Dataset(folder, spec, fps, task_text or task_name.replace("_", " "), keyframe_every)
        for e in range(len(store)):
            dataset.add(store.episode(e), f"{store.path} episode {e}")
        dataset.finish(task_name)
    return out


class _Dataset:
    """A LeRobot dataset being written into ``folder``: episodes added one by one (their frames
    to the videos at once, their columns, metadata and stats kept), the parquet files and the
    metadata written by :meth:`finish`."""

    def __init__(self, folder: Path, spec: WindowSpec, fps: int, task_text: str, keyframe_every: int):
        self.folder, self.spec, self.fps, self.task_text, self.keyframe_every = folder, spec, fps, task_text, keyframe_every
        self.columns: dict[str, list[np.ndarray]] = {key: [] for key in _NUMERIC}
        self.ft_rows: dict[str, list[np.ndarray]] = {"episode_index": [], "time_s": [], "ft": []}
        self.episodes: dict[str, list] = {}
        self.image_samples: dict[str, list[np.ndarray]] = {camera: [] for camera in CAMERAS}
        self.writers: dict[str, _VideoWriter] = {}
        self.size, self.n_frames, self.n_episodes = None, 0, 0

    def add(self, episode, name: str) -> None:
        e, first = self.n_episodes, self.n_frames
        own = _episode_columns(episode, self.ft_rows, name, e, first, self.spec, self.fps)
        n = len(own["index"])
        row = {"episode_index": e, "tasks": [self.task_text], "length": n, "data/chunk_index": 0, "data/file_index": 0,
               "dataset_from_index": first, "dataset_to_index": first + n}
        stats = {key: feature_stats(values) for key, values in own.items()}
        for camera in CAMERAS:
            images = episode[camera].data[:n]
            self._check_size(images, name, camera)
            video, writer = f"videos/{_video_key(camera)}", self.writers[camera]
            row.update({f"{video}/chunk_index": 0, f"{video}/file_index": 0,
                        f"{video}/from_timestamp": writer.frames / self.fps})
            writer.write(images)
            row[f"{video}/to_timestamp"] = writer.frames / self.fps
            sample = images[np.unique(np.linspace(0, n - 1, min(n, IMAGE_STATS_FRAMES)).round().astype(int))]
            self.image_samples[camera].append(sample)
            stats[_video_key(camera)] = feature_stats(sample, image=True)
        row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        row.update({f"stats/{key}/{stat}": value for key, values in stats.items() for stat, value in values.items()})
        for key, value in row.items():
            self.episodes.setdefault(key, []).append(value)
        for key, values in own.items():
            self.columns[key].append(values)
        self.n_frames, self.n_episodes = first + n, e + 1

    def _check_size(self, images: np.ndarray, name: str, camera: str) -> None:
        """The first episode's images set the videos' size (even, for yuv420p); every other must match."""
        if self.size is None:
            self.size = images.shape[1:3]
            if self.size[0] % 2 or self.size[1] % 2:
                raise ValueError(f"{name}: images of {self.size} px; H.264 (yuv420p) needs even sizes")
            self.writers = {c: _VideoWriter(self.folder / "videos" / _video_key(c) / f"{_CHUNK}.mp4", self.fps, self.size,
                                            self.keyframe_every) for c in CAMERAS}
        if images.shape[1:3] != self.size:
            raise ValueError(f"{name}, stream {camera!r}: images of {images.shape[1:3]}, episode 0's are {self.size}")

    def finish(self, task_name: str) -> None:
        import pyarrow as pa

        for writer in self.writers.values():
            writer.close()
        data = {key: np.concatenate(values) for key, values in self.columns.items()}
        _write_parquet(pa.table({key: _column(values) for key, values in data.items()}),
                       self.folder / "data" / f"{_CHUNK}.parquet")
        _write_parquet(pa.table({k: _column(np.concatenate(v)) for k, v in self.ft_rows.items()}),
                       self.folder / "ft" / f"{_CHUNK}.parquet")
        _write_parquet(pa.table({key: pa.array(values) for key, values in self.episodes.items()}),
                       self.folder / "meta" / "episodes" / f"{_CHUNK}.parquet")
        _write_tasks(self.folder / "meta" / "tasks.parquet", [self.task_text])
        stats = {key: feature_stats(values) for key, values in data.items()}
        stats.update({_video_key(camera): feature_stats(np.concatenate(samples), image=True)
                      for camera, samples in self.image_samples.items()})
        write_json_atomic(self.folder / "meta" / "stats.json", stats)
        write_json_atomic(self.folder / "meta" / "info.json", _info(self.n_frames, self.n_episodes, self.fps, self.size,
                                                                    self.spec, task_name, self.keyframe_every))


def _episode_columns(episode, ft_rows: dict, name: str, e: int, first: int, spec: WindowSpec,
                     fps: int) -> dict[str, np.ndarray]:
    """One episode's frames (those with an action) as the data's columns, (n, ...) each; its native
    F/T stream appended to ``ft_rows``."""
    arrays = EpisodeArrays.from_episode(episode, name, actions="target_action")
    n = len(arrays.action)
    ft, ft_pad = select_ft(arrays, arrays.image_time_s[:n], spec)
    ft = ft.astype(np.float32)  # (n, T_ft, 6)
    ft_rows["episode_index"].append(np.full(len(arrays.ft_time_s), e, dtype=np.int64))
    ft_rows["time_s"].append(arrays.ft_time_s)
    ft_rows["ft"].append(arrays.ft.astype(np.float32))
    return {"observation.state": arrays.pose[:n].astype(np.float32), "observation.environment_state": ft.reshape(n, -1),
            "observation.ft_padded": ft_pad.astype(np.float32),
            "action": arrays.action.astype(np.float32), "action.tracked": episode["action"].data[:n].astype(np.float32),
            "observation.time_s": arrays.image_time_s[:n].astype(np.float64),
            "timestamp": (np.arange(n) / fps).astype(np.float32), "frame_index": np.arange(n, dtype=np.int64),
            "episode_index": np.full(n, e, dtype=np.int64), "index": np.arange(first, first + n, dtype=np.int64),
            "task_index": np.zeros(n, dtype=np.int64)}


def feature_stats(values: np.ndarray, image: bool = False) -> dict[str, list]:
    """LeRobot's statistics of one feature over its frames ``values`` (N, ...): min, max, mean,
    std, count and :data:`QUANTILES`, each of the feature's shape ((1,) for a scalar); for
    ``image`` frames (N, H, W, 3) uint8, per channel, shaped (3, 1, 1), in [0, 1]. Exact
    quantiles (LeRobot's writer estimates them from histograms)."""
    x = np.asarray(values, dtype=np.float64)
    if image:
        x = x.reshape(-1, 3) / 255.0
    elif x.ndim == 1:
        x = x[:, None]
    stats = {"min": x.min(axis=0), "max": x.max(axis=0), "mean": x.mean(axis=0), "std": x.std(axis=0),
             **{name: np.quantile(x, q, axis=0) for name, q in QUANTILES.items()}}
    shaped = {k: (v.reshape(3, 1, 1) if image else v).tolist() for k, v in stats.items()}
    return {**shaped, "count": [len(values)]}


def _column(values: np.ndarray):
    """A pyarrow array of (N, ...) values: scalars as they are, (N, a, b) as nested fixed-size lists."""
    import pyarrow as pa

    array = pa.array(values.reshape(-1))
    for width in reversed(values.shape[1:]):
        array = pa.FixedSizeListArray.from_arrays(array, width)
    return array


def _write_parquet(table, path: Path) -> None:
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def _write_tasks(path: Path, tasks: list[str]) -> None:
    """The tasks as LeRobot keeps them: a pandas frame indexed by the task's text, with its task_index."""
    import pandas as pd

    path.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame({"task_index": np.arange(len(tasks), dtype=np.int64)}, index=pd.Index(tasks, name="task")).to_parquet(path)


def _info(n_frames: int, n_episodes: int, fps: int, size, spec: WindowSpec, task_name: str, keyframe_every: int) -> dict:
    height, width = (int(v) for v in size)
    video = {"dtype": "video", "shape": [height, width, 3], "names": ["height", "width", "channels"],
             "info": {"video.height": height, "video.width": width, "video.codec": "h264", "video.pix_fmt": "yuv420p",
                      "video.is_depth_map": False, "video.fps": fps, "video.channels": 3, "has_audio": False,
                      "video.g": keyframe_every}}
    pose = ["x", "y", "z", "r1", "r2", "r3", "r4", "r5", "r6"]
    action = pose + ["width"]
    wrench = ["fx", "fy", "fz", "tx", "ty", "tz"]
    ft_info = {"ft_rate_hz": spec.ft_rate_hz, "window_s": spec.window_s, "units": "N, Nm",
               "frame": "F/T sensor, gravity-compensated", "antialias": spec.antialias}
    features = {
        **{_video_key(camera): video for camera in CAMERAS},
        "observation.state": {"dtype": "float32", "shape": [9], "names": pose},
        "observation.ft_padded": {"dtype": "float32", "shape": [spec.n_ft], "names": ["sample"],
                                  "info": {"meaning": "1.0 where the slot repeats an older sample: before the stream's "
                                                      "first, across a gap, or past its end"}},
        "observation.environment_state": {"dtype": "float32", "shape": [spec.n_ft * 6],
                                          "names": [f"{w}_{k}" for k in range(spec.n_ft) for w in wrench],
                                          "info": {**ft_info, "window_shape": [spec.n_ft, 6],
                                                   "layout": "the F/T window (sample, fx fy fz tx ty tz), sample-major"}},
        "observation.time_s": {"dtype": "float64", "shape": [1], "names": None},
        "action": {"dtype": "float32", "shape": [10], "names": action,
                   "info": {"source": "the demonstrator's commanded target, TCP frame (m, rotation_6d, m)"}},
        "action.tracked": {"dtype": "float32", "shape": [10], "names": action,
                           "info": {"source": "the tracked TCP, TCP frame (m, rotation_6d, m)"}},
        **{key: {"dtype": "int64", "shape": [1], "names": None}
           for key in ("frame_index", "episode_index", "index", "task_index")},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    }
    return {"codebase_version": "v3.0", "robot_type": "manipforce_handheld_sim", "total_episodes": n_episodes,
            "total_frames": n_frames, "total_tasks": 1, "chunks_size": 1000, "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200, "fps": fps, "splits": {"train": f"0:{n_episodes}"},
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
            "features": features, "manipforce_lite": {"task": task_name, "ft_stream_path": f"ft/{_CHUNK}.parquet"}}


class _VideoWriter:
    """H.264 frames into one mp4, at a constant rate (frame k at k / fps), a keyframe every
    ``keyframe_every`` frames."""

    def __init__(self, path: Path, fps: int, size, keyframe_every: int):
        import av

        path.parent.mkdir(parents=True, exist_ok=True)
        self._container = av.open(str(path), mode="w")
        self._stream = self._container.add_stream("libx264", rate=fps)
        self._stream.height, self._stream.width = (int(v) for v in size)
        self._stream.pix_fmt = "yuv420p"
        # A fixed GOP (no keyframes at scene cuts), so a random read decodes at most keyframe_every frames.
        self._stream.options = {"crf": "18", "preset": "medium", "g": str(keyframe_every),
                                "keyint_min": str(keyframe_every), "sc_threshold": "0"}
        self.frames = 0

    def write(self, images: np.ndarray) -> None:
        import av

        for image in images:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
            frame.pts = self.frames
            for packet in self._stream.encode(frame):
                self._container.mux(packet)
            self.frames += 1

    def close(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()


def read_observation(dataset: str | Path, index: int) -> dict[str, np.ndarray]:
    """The ``observation.*`` features of frame ``index`` of an exported dataset, as numpy: the
    data's columns in their features' shapes and dtypes, and each camera's frame decoded from its
    video, (3, H, W) uint8 channel-first (what LeRobot gives, before it scales images to [0, 1]).
    The frame layout :meth:`~manipforce_lite.sim.env.ManipForceEnv.dataset_observation` shares."""
    import pyarrow.parquet as pq

    root = Path(dataset)
    features = json.loads((root / "meta" / "info.json").read_text())["features"]
    table = pq.read_table(root / "data" / f"{_CHUNK}.parquet")
    if not 0 <= index < table.num_rows:
        raise IndexError(f"{root}: frame {index} of {table.num_rows}")
    out = {}
    for key, feature in features.items():
        if not key.startswith("observation."):
            continue
        if feature["dtype"] == "video":
            frames = read_video(root / "videos" / key / f"{_CHUNK}.mp4", stop=index + 1)
            out[key] = np.ascontiguousarray(frames[index].transpose(2, 0, 1))
        else:
            value = np.asarray(table[key][index].as_py(), dtype=feature["dtype"])
            out[key] = value.reshape(feature["shape"])
    return out


def read_video(path: str | Path, stop: int | None = None) -> np.ndarray:
    """(N, H, W, 3) uint8 frames of an exported video (for checks and simple readers): all of
    them, or the first ``stop``."""
    import av

    frames = []
    with av.open(str(Path(path))) as container:
        for frame in container.decode(video=0):
            if stop is not None and len(frames) >= stop:
                break
            frames.append(frame.to_ndarray(format="rgb24"))
    return np.stack(frames)

