"""Episodes on disk: a zarr store where every stream keeps its own clock.

Layout (zarr v3)::

    store.zarr/
      zarr.json                  root group; attrs: schema name, schema version, stream specs
      index.json                 the committed episodes: per episode its metadata and, per
                                 stream, the rows [start, end) it owns   <- the commit point
      streams/<name>/data        samples of every episode, concatenated along axis 0
      streams/<name>/time_s      float64 seconds on the episode's clock, one per sample

Every stream has its own timestamps and its own episode boundaries: a 30 Hz camera and a
200 Hz F/T sensor are never forced onto one clock (the paper's windowing needs their true
times). Appending an episode writes its rows past the committed end, then replaces index.json
atomically; a crash mid-episode leaves rows no index entry points to, which the next append
overwrites. So a crash loses that episode only, never the store. Readers touch only the rows
and streams they ask for. Writers take an exclusive lock (``.lock``, POSIX) for each append and
read the committed index again under it, so two writers on one store (two processes, or two
handles opened at different times) never overwrite each other's episodes.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from .files import write_json_atomic

__all__ = ["StreamSpec", "Stream", "Episode", "RecordingError", "RecordingStore", "RAW_SCHEMA",
           "validate_episode"]

SCHEMA_VERSION = 1


class RecordingError(ValueError):
    """A store or an episode is malformed; the message names the file, the stream and the index."""


@dataclass(frozen=True)
class StreamSpec:
    """What a stream holds.

    Attributes:
        dtype: numpy dtype name of the samples.
        shape: trailing shape of one sample (``()`` for scalars); None: fixed by the first
            episode written (camera images, whose size a store chooses).
        allow_nan: NaN marks a missing measurement (a tracker frame without a cube pose).
        doc: what it is, with frame and units.
    """

    dtype: str
    shape: tuple[int, ...] | None
    allow_nan: bool = False
    doc: str = ""


# The raw recording of a demonstration (or a calibration), as the rig or the simulator records it.
RAW_SCHEMA: dict[str, StreamSpec] = {
    "cam_wide": StreamSpec("uint8", None, doc="wide wrist camera RGB (H, W, 3), 30 Hz"),
    "cam_close": StreamSpec("uint8", None, doc="close wrist camera RGB (H, W, 3), 30 Hz"),
    "ft_raw": StreamSpec("float64", (6,), doc="raw F/T [N, Nm], ft frame, tool on sensor, 200 Hz"),
    "imu": StreamSpec("float64", (6,), doc="IMU [specific force m/s^2, angular velocity rad/s], imu frame"),
    "tracker": StreamSpec("float64", (8,), allow_nan=True,
                          doc="cube pose in the tracker's optical frame [x, y, z m, qw, qx, qy, qz] + "
                              "reprojection RMS px; NaN when no pose, 30 Hz"),
    "jaw_width": StreamSpec("float64", (), allow_nan=True, doc="gripper opening from the jaw markers, m; NaN if unseen"),
    "target_pose": StreamSpec("float64", (7,), doc="commanded compliance target (ft frame), world"),
    "expert_target_pose": StreamSpec("float64", (7,), doc="with injected target noise (DART) only: the "
                                                          "demonstrator's own target (ft frame), world"),
    "truth_tcp_pose": StreamSpec("float64", (7,), doc="ground truth TCP pose, world (evaluation only)"),
    "truth_object_pose": StreamSpec("float64", (7,), doc="ground truth pose of the manipulated object, world"),
    "truth_gripper_width": StreamSpec("float64", (), doc="ground truth opening, m"),
}


@dataclass(frozen=True)
class Stream:
    """One stream of one episode: (N,) timestamps in seconds and (N, ...) samples."""

    time_s: np.ndarray
    data: np.ndarray

    def __len__(self) -> int:
        return len(self.time_s)


@dataclass
class Episode:
    """Streams by name, plus metadata (task, seed, kind, success, ...)."""

    streams: dict[str, Stream]
    meta: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> Stream:
        try:
            return self.streams[name]
        except KeyError:
            raise KeyError(f"episode has no stream {name!r}; it has {sorted(self.streams)}") from None

    @property
    def duration_s(self) -> float:
        ends = [s.time_s[-1] for s in self.streams.values() if len(s)]
        return float(max(ends)) if ends else 0.0


def validate_episode(episode: Episode, schema: dict[str, StreamSpec], where: str = "episode") -> None:
    """Raise RecordingError naming the stream and index of the first problem: an unknown stream,
    mismatched lengths, wrong dtype or sample shape, timestamps not strictly increasing or not
    finite, or non-finite samples in a stream that does not allow NaN; an episode without
    streams or with an empty one."""
    if not episode.streams:
        raise RecordingError(f"{where}: the episode has no streams")
    for name, stream in episode.streams.items():
        if name not in schema:
            raise RecordingError(f"{where}: unknown stream {name!r} (known: {sorted(schema)})")
        spec = schema[name]
        t, x = np.asarray(stream.time_s), np.asarray(stream.data)
        if t.ndim != 1 or x.ndim == 0 or len(t) != len(x):
            raise RecordingError(f"{where}, stream {name!r}: {t.size} timestamps for {len(x) if x.ndim else 0} samples")
        if len(t) == 0:
            raise RecordingError(f"{where}, stream {name!r}: no samples (leave an empty stream out)")
        if spec.shape is not None and x.shape[1:] != spec.shape:
            raise RecordingError(f"{where}, stream {name!r}: samples of shape {x.shape[1:]}, expected {spec.shape}")
        if x.dtype != np.dtype(spec.dtype):
            raise RecordingError(f"{where}, stream {name!r}: dtype {x.dtype}, expected {spec.dtype}")
        bad_t = ~np.isfinite(t)
        if bad_t.any():
            raise RecordingError(f"{where}, stream {name!r}: timestamp {int(np.argmax(bad_t))} is not finite")
        steps = np.diff(t)
        if np.any(steps <= 0):
            i = int(np.argmax(steps <= 0)) + 1
            raise RecordingError(f"{where}, stream {name!r}: timestamps not increasing at index {i} "
                                 f"({t[i]:.6f} s after {t[i - 1]:.6f} s)")
        if x.dtype.kind == "f" and not spec.allow_nan:
            finite = np.isfinite(x.reshape(len(x), -1)).all(axis=1)
            if not finite.all():
                raise RecordingError(f"{where}, stream {name!r}: non-finite sample at index {int(np.argmin(finite))}")


def _compressor(dtype: str):
    # Images: zstd with bit-shuffle; floats: zstd with byte-shuffle (their high bytes repeat).
    return BloscCodec(cname="zstd", clevel=5, shuffle="bitshuffle" if dtype == "uint8" else "shuffle")


class RecordingStore:
    """A zarr store of episodes (see the module docstring). Open with :meth:`create` or :meth:`open`."""

    def __init__(self, path: Path, group: zarr.Group, schema: dict[str, StreamSpec], index: list[dict],
                 schema_name: str):
        self.path, self._group, self.schema, self._index = path, group, schema, index
        self.schema_name = schema_name

    # --- opening ---
    @classmethod
    def create(cls, path: str | Path, schema: dict[str, StreamSpec] = RAW_SCHEMA, *, name: str = "raw",
               exist_ok: bool = False) -> "RecordingStore":
        """A new, empty store at ``path`` (or the existing one, if ``exist_ok`` and its schema matches)."""
        path = Path(path)
        if (path / "index.json").exists():
            if not exist_ok:
                raise FileExistsError(f"{path} already holds a recording store")
            store = cls.open(path)
            if store.schema_name != name:
                raise RecordingError(f"{path}: holds a {store.schema_name!r} store, not {name!r}")
            return store
        group = zarr.open_group(str(path), mode="w", zarr_format=3)
        group.attrs.update({"schema": name, "schema_version": SCHEMA_VERSION,
                            "streams": {k: {"dtype": v.dtype, "shape": None if v.shape is None else list(v.shape),
                                            "allow_nan": v.allow_nan, "doc": v.doc} for k, v in schema.items()}})
        write_json_atomic(path / "index.json", {"schema_version": SCHEMA_VERSION, "episodes": []})
        return cls(path, group, dict(schema), [], name)

    @classmethod
    def open(cls, path: str | Path, mode: str = "a") -> "RecordingStore":
        """Open an existing store; RecordingError names what is missing or malformed."""
        path = Path(path)
        index_file = path / "index.json"
        try:
            index = json.loads(index_file.read_text())
        except FileNotFoundError:
            raise RecordingError(f"{path}: not a recording store (no index.json)") from None
        except json.JSONDecodeError as e:
            raise RecordingError(f"{index_file}: corrupt index ({e})") from None
        try:
            group = zarr.open_group(str(path), mode=mode)
            attrs = dict(group.attrs)
        except Exception as e:  # zarr raises several types for a damaged zarr.json
            raise RecordingError(f"{path / 'zarr.json'}: cannot open the store ({e})") from None
        if attrs.get("schema_version") != SCHEMA_VERSION or index.get("schema_version") != SCHEMA_VERSION:
            raise RecordingError(f"{path}: schema version {attrs.get('schema_version')}, this kit reads {SCHEMA_VERSION}")
        schema = {k: StreamSpec(v["dtype"], None if v["shape"] is None else tuple(v["shape"]), v["allow_nan"], v["doc"])
                  for k, v in attrs["streams"].items()}
        return cls(path, group, schema, index["episodes"], attrs.get("schema", "raw"))

    # --- writing ---
    def _committed_rows(self, name: str) -> int:
        return max((e["streams"][name][1] for e in self._index if name in e["streams"]), default=0)

    @contextlib.contextmanager
    def _writing(self):
        """Hold the store's write lock and bring the index up to what is committed on disk
        (another writer may have appended since this handle read it)."""
        try:
            import fcntl
        except ImportError:  # not POSIX: no lock between processes
            fcntl = None
        with open(self.path / ".lock", "a") as lock:
            if fcntl is not None:
                fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                index_file = self.path / "index.json"
                try:
                    self._index = json.loads(index_file.read_text())["episodes"]
                except (OSError, json.JSONDecodeError, KeyError) as e:
                    raise RecordingError(f"{index_file}: cannot read the committed index ({e})") from None
                yield
            finally:
                if fcntl is not None:
                    fcntl.flock(lock, fcntl.LOCK_UN)

    def append(self, episode: Episode, unless_present: tuple[str, ...] = ()) -> int:
        """Validate and append one episode atomically; returns its index. ``unless_present``:
        metadata keys (e.g. ``("kind", "seed")``) that identify the episode; when a committed
        episode already has the same values, nothing is appended and its index is returned.
        The check runs under the write lock, so two writers recording the same seed into one
        store commit it once."""
        validate_episode(episode, self.schema, f"{self.path}, new episode")
        with self._writing():
            if unless_present:
                wanted = {key: _jsonable(episode.meta.get(key)) for key in unless_present}
                for entry in self._index:
                    if all(entry["meta"].get(key) == value for key, value in wanted.items()):
                        return entry["id"]
            return self._append(episode)

    def _append(self, episode: Episode) -> int:
        where = f"{self.path}, new episode {len(self._index)}"
        ranges = {}
        for name, stream in episode.streams.items():
            data = np.asarray(stream.data)
            spec = self.schema[name]
            key = f"streams/{name}"
            if key not in self._group:
                chunk_rows = 32 if data.ndim >= 3 else 4096
                self._group.create_array(f"{key}/data", shape=(0, *data.shape[1:]), dtype=spec.dtype,
                                         chunks=(chunk_rows, *data.shape[1:]), compressors=_compressor(spec.dtype))
                self._group.create_array(f"{key}/time_s", shape=(0,), dtype="float64", chunks=(4096,),
                                         compressors=_compressor("float64"))
            arrays = self._group[f"{key}/data"], self._group[f"{key}/time_s"]
            if arrays[0].shape[1:] != data.shape[1:]:
                raise RecordingError(f"{where}, stream {name!r}: samples of shape {data.shape[1:]}, the store holds "
                                     f"{arrays[0].shape[1:]}")
            start = self._committed_rows(name)
            for array, values in zip(arrays, (data, np.asarray(stream.time_s, dtype=np.float64))):
                if array.shape[0] != start:  # rows of an append that crashed before committing
                    array.resize((start, *array.shape[1:]))
                array.append(values)
            ranges[name] = [start, start + len(data)]
        entry = {"id": len(self._index), "meta": _jsonable(episode.meta), "streams": ranges}
        write_json_atomic(self.path / "index.json", {"schema_version": SCHEMA_VERSION, "episodes": self._index + [entry]})
        self._index.append(entry)
        return entry["id"]

    # --- reading ---
    def __len__(self) -> int:
        return len(self._index)

    def meta(self, episode: int) -> dict:
        return self._entry(episode)["meta"]

    def _entry(self, episode: int) -> dict:
        if not 0 <= episode < len(self._index):
            raise IndexError(f"{self.path}: episode {episode} out of range (store holds {len(self._index)})")
        return self._index[episode]

    def stream_names(self, episode: int) -> list[str]:
        return sorted(self._entry(episode)["streams"])

    def stream(self, episode: int, name: str) -> Stream:
        """One stream of one episode, reading only its rows."""
        entry = self._entry(episode)
        if name not in entry["streams"]:
            raise RecordingError(f"{self.path}: episode {episode} has no stream {name!r} "
                                 f"(it has {sorted(entry['streams'])})")
        start, end = entry["streams"][name]
        try:
            data, time_s = self._group[f"streams/{name}/data"], self._group[f"streams/{name}/time_s"]
        except KeyError:
            raise RecordingError(f"{self.path / 'streams' / name}: missing from the store") from None
        for label, array in (("data", data), ("time_s", time_s)):
            if array.shape[0] < end:
                raise RecordingError(f"{self.path / 'streams' / name / label}: holds {array.shape[0]} rows, episode "
                                     f"{episode} needs rows {start}-{end} (truncated store?)")
        try:
            return Stream(time_s[start:end], data[start:end])
        except Exception as e:  # a damaged chunk
            raise RecordingError(f"{self.path / 'streams' / name}: cannot read episode {episode}'s rows "
                                 f"{start}-{end} ({type(e).__name__}: {e})") from None

    def episode(self, episode: int, streams: list[str] | None = None) -> Episode:
        """An episode (all its streams, or those named), validated."""
        names = streams if streams is not None else self.stream_names(episode)
        result = Episode({name: self.stream(episode, name) for name in names}, dict(self.meta(episode)))
        validate_episode(result, self.schema, f"{self.path}, episode {episode}")
        return result

    def validate(self) -> list[str]:
        """Check every episode; returns one message per bad episode (empty: all good). A bad
        episode does not stop the others from being read."""
        problems = []
        for i in range(len(self)):
            try:
                self.episode(i)
            except RecordingError as e:
                problems.append(str(e))
        rows: dict[str, list[tuple[int, int, int]]] = {}
        for entry in self._index:
            for name, (start, end) in entry["streams"].items():
                rows.setdefault(name, []).append((start, end, entry["id"]))
        for name, ranges in sorted(rows.items()):
            ranges.sort()
            for (start_a, end_a, a), (start_b, end_b, b) in zip(ranges, ranges[1:]):
                if start_b < end_a:  # each episode's rows are its own: an index written by hand, or two writers
                    problems.append(f"{self.path}: episodes {a} and {b} share rows {start_b}-{min(end_a, end_b)} of "
                                    f"stream {name!r}")
        return problems

    def fingerprint(self) -> str:
        """A hash of the committed index (episodes, their metadata and row ranges): equal for
        stores holding the same recordings, different after any append or re-recording."""
        text = json.dumps({"schema_version": SCHEMA_VERSION, "episodes": self._index}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def nbytes_stored(self) -> int:
        """Bytes on disk (compressed)."""
        return sum(f.stat().st_size for f in self.path.rglob("*") if f.is_file())


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value
