"""Export of a kit training store as a LeRobot dataset (format v3.0), F/T windows included.

Layout written (one chunk, one file per kind, every episode concatenated, as LeRobot does):

    meta/info.json                        codebase_version "v3.0", fps, features, path templates
    meta/stats.json                       per feature: min, max, mean, std (over every frame)
    meta/tasks.parquet                    the task's text -> task_index 0
    meta/episodes/chunk-000/file-000.parquet
                                          per episode: length, its rows (dataset_from_index,
                                          dataset_to_index), its span in each video
    data/chunk-000/file-000.parquet       one row per frame (below)
    videos/observation.images.<camera>/chunk-000/file-000.mp4
                                          H.264 (yuv420p), frame k of an episode at k / fps
    ft/chunk-000/file-000.parquet         the kit's addition: the whole F/T stream at its
                                          native rate (episode_index, time_s, ft), for windows
                                          of another rate or length than the exported one

A frame is every image frame that has an action (all but each episode's last). Its row holds
``observation.state`` (TCP position and rotation_6d, 9), ``observation.ft`` (the F/T window
ending at the frame, T_ft x 6, N and Nm, sensor frame, gravity-compensated: exactly the kit's
:func:`~manipforce_lite.windowing.select_ft` at ``ft_rate_hz`` and ``ft_window_s``) with
``observation.ft_is_pad``, ``action`` (the step of the demonstrator's commanded target, the
kit's default; 10: position, rotation_6d, width), ``action.tracked`` (the tracked TCP's step),
``observation.time_s`` (the frame's own time on the episode's clock; ``timestamp`` is
frame_index / fps, as LeRobot indexes its videos) and LeRobot's ``frame_index``,
``episode_index``, ``index``, ``task_index``.

Needs the ``lerobot`` extra (pyarrow, av); no torch beyond the kit's, no torchvision.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from .files import write_json_atomic
from .hardware import FT_NATIVE_RATE_HZ
from .recording import RecordingStore
from .windowing import EpisodeArrays, WindowSpec, select_ft

__all__ = ["export_lerobot", "read_video", "CAMERAS"]

CAMERAS = ("cam_wide", "cam_close")
_CHUNK = "chunk-000/file-000"


def _video_key(camera: str) -> str:
    return f"observation.images.{camera}"


def export_lerobot(store: RecordingStore | str | Path, out_dir: str | Path, *, ft_rate_hz: float = FT_NATIVE_RATE_HZ,
                   ft_window_s: float | None = None, fps: int = 30, task_text: str | None = None) -> Path:
    """Write ``store``'s episodes (a training store, processing.TRAINING_SCHEMA) as a LeRobot
    v3.0 dataset in ``out_dir`` (see the module docstring); returns ``out_dir``. The folder is
    built beside ``out_dir`` and renamed into place, so a failure leaves no half dataset;
    ``out_dir`` must not exist yet."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    store = store if isinstance(store, RecordingStore) else RecordingStore.open(store)
    out = Path(out_dir)
    if out.exists():
        raise FileExistsError(f"{out} exists; export into a new folder")
    if not len(store):
        raise ValueError(f"{store.path}: no episodes to export")
    spec = WindowSpec(ft_rate_hz=ft_rate_hz, ft_window_s=ft_window_s)
    meta0 = store.meta(0)
    task_name = meta0.get("task", "manipulation")
    task_text = task_text or task_name.replace("_", " ")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}."))
    try:
        rows: dict[str, list] = {k: [] for k in ("observation.state", "observation.ft", "observation.ft_is_pad", "action",
                                                 "action.tracked", "observation.time_s", "timestamp", "frame_index",
                                                 "episode_index", "index", "task_index")}
        ft_rows: dict[str, list] = {"episode_index": [], "time_s": [], "ft": []}
        episodes: dict[str, list] = {"episode_index": [], "tasks": [], "length": [], "data/chunk_index": [],
                                     "data/file_index": [], "dataset_from_index": [], "dataset_to_index": []}
        writers, size = {}, None
        first = 0
        for e in range(len(store)):
            episode = store.episode(e)
            frames = {camera: episode[camera].data[:len(episode["action"])] for camera in CAMERAS}
            if size is None:
                size = frames[CAMERAS[0]].shape[1:3]
                if size[0] % 2 or size[1] % 2:
                    raise ValueError(f"{store.path}: images of {size} px; H.264 (yuv420p) needs even sizes")
                writers = {camera: _VideoWriter(tmp / "videos" / _video_key(camera) / f"{_CHUNK}.mp4", fps, size)
                           for camera in CAMERAS}
            for camera, images in frames.items():
                if images.shape[1:3] != size:
                    raise ValueError(f"{store.path} episode {e}, stream {camera!r}: images of {images.shape[1:3]}, "
                                     f"episode 0's are {size}")
                video = f"videos/{_video_key(camera)}"
                episodes.setdefault(f"{video}/chunk_index", []).append(0)
                episodes.setdefault(f"{video}/file_index", []).append(0)
                episodes.setdefault(f"{video}/from_timestamp", []).append(writers[camera].frames / fps)
                writers[camera].write(images)
                episodes.setdefault(f"{video}/to_timestamp", []).append(writers[camera].frames / fps)
            n = _add_episode_rows(rows, ft_rows, episode, f"{store.path} episode {e}", e, first, spec, fps)
            for key, value in (("episode_index", e), ("tasks", [task_text]), ("length", n), ("data/chunk_index", 0),
                               ("data/file_index", 0), ("dataset_from_index", first), ("dataset_to_index", first + n)):
                episodes[key].append(value)
            first += n
        for writer in writers.values():
            writer.close()
        data = pa.table({key: _column(values) for key, values in rows.items()})
        _write_parquet(pq, data, tmp / "data" / f"{_CHUNK}.parquet")
        _write_parquet(pq, pa.table({k: _column(v) for k, v in ft_rows.items()}), tmp / "ft" / f"{_CHUNK}.parquet")
        _write_parquet(pq, pa.table({k: _column(v) for k, v in episodes.items()}),
                       tmp / "meta" / "episodes" / f"{_CHUNK}.parquet")
        _write_parquet(pq, pa.table({"task": [task_text], "task_index": [0]}), tmp / "meta" / "tasks.parquet")
        write_json_atomic(tmp / "meta" / "stats.json", _stats(rows))
        write_json_atomic(tmp / "meta" / "info.json", _info(first, len(store), fps, size, spec, task_name))
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _add_episode_rows(rows: dict, ft_rows: dict, episode, name: str, e: int, first: int, spec: WindowSpec,
                      fps: int) -> int:
    """Append one episode's frames (those with an action) to the data rows and its native F/T
    stream to ``ft_rows``; the number of frames."""
    arrays = EpisodeArrays.from_episode(episode, name, actions="target_action")
    n = len(arrays.action)
    ft, ft_pad = select_ft(arrays, arrays.image_time_s[:n], spec)
    rows["observation.state"] += list(arrays.pose[:n].astype(np.float32))
    rows["observation.ft"] += list(ft.astype(np.float32))
    rows["observation.ft_is_pad"] += list(ft_pad)
    rows["action"] += list(arrays.action.astype(np.float32))
    rows["action.tracked"] += list(episode["action"].data[:n].astype(np.float32))
    rows["observation.time_s"] += list(arrays.image_time_s[:n])
    rows["timestamp"] += list(np.arange(n, dtype=np.float32) / fps)
    rows["frame_index"] += list(range(n))
    rows["episode_index"] += [e] * n
    rows["index"] += list(range(first, first + n))
    rows["task_index"] += [0] * n
    ft_rows["episode_index"] += [e] * len(arrays.ft_time_s)
    ft_rows["time_s"] += list(arrays.ft_time_s)
    ft_rows["ft"] += list(arrays.ft.astype(np.float32))
    return n


def _column(values: list):
    """A pyarrow array: scalars as they are, (…) arrays as nested fixed-size lists."""
    import pyarrow as pa

    first = values[0] if values else None
    if isinstance(first, np.ndarray):
        stacked = np.stack(values)
        array = pa.array(stacked.reshape(-1))
        for width in reversed(stacked.shape[1:]):
            array = pa.FixedSizeListArray.from_arrays(array, width)
        return array
    return pa.array(values)


def _write_parquet(pq, table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def _stats(rows: dict) -> dict:
    out = {}
    for key in ("observation.state", "observation.ft", "action", "action.tracked"):
        values = np.stack(rows[key]).astype(np.float64)
        out[key] = {name: getattr(np, name)(values, axis=0).tolist() for name in ("min", "max", "mean", "std")}
    return out


def _info(n_frames: int, n_episodes: int, fps: int, size, spec: WindowSpec, task_name: str) -> dict:
    height, width = (int(v) for v in size)
    video = {"dtype": "video", "shape": [height, width, 3], "names": ["height", "width", "channels"],
             "info": {"video.height": height, "video.width": width, "video.codec": "h264", "video.pix_fmt": "yuv420p",
                      "video.is_depth_map": False, "video.fps": fps, "video.channels": 3, "has_audio": False}}
    pose = ["x", "y", "z", "r1", "r2", "r3", "r4", "r5", "r6"]
    action = pose + ["width"]
    features = {
        **{_video_key(camera): video for camera in CAMERAS},
        "observation.state": {"dtype": "float32", "shape": [9], "names": pose},
        "observation.ft": {"dtype": "float32", "shape": [spec.n_ft, 6], "names": ["sample", "fx fy fz tx ty tz"],
                           "info": {"ft_rate_hz": spec.ft_rate_hz, "window_s": spec.window_s, "units": "N, Nm",
                                    "frame": "F/T sensor, gravity-compensated", "antialias": spec.antialias}},
        "observation.ft_is_pad": {"dtype": "bool", "shape": [spec.n_ft], "names": ["sample"]},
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
    """H.264 frames into one mp4, at a constant rate (frame k at k / fps)."""

    def __init__(self, path: Path, fps: int, size):
        import av

        path.parent.mkdir(parents=True, exist_ok=True)
        self._container = av.open(str(path), mode="w")
        self._stream = self._container.add_stream("libx264", rate=fps)
        self._stream.height, self._stream.width = (int(v) for v in size)
        self._stream.pix_fmt = "yuv420p"
        self._stream.options = {"crf": "18", "preset": "medium"}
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


def read_video(path: str | Path) -> np.ndarray:
    """(N, H, W, 3) uint8 frames of an exported video (for checks and simple readers)."""
    import av

    with av.open(str(Path(path))) as container:
        return np.stack([frame.to_ndarray(format="rgb24") for frame in container.decode(video=0)])

