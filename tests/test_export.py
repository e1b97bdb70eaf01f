import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from manipforce_lite.export import export_lerobot, read_video
from manipforce_lite.recording import Episode, RecordingStore, Stream
from manipforce_lite.windowing import EpisodeArrays, WindowSpec, select_ft
from test_cli import _training_store


def _with_numbered_frames(store_path, out_path):
    """The store again, each frame a smooth image whose brightness says its index (8 k + 20),
    so a decoded video shows which frame it holds."""
    source = RecordingStore.open(store_path)
    out = RecordingStore.create(out_path, source.schema, name="training")
    for e in range(len(source)):
        episode = source.episode(e)
        n, px = episode["cam_wide"].data.shape[:2]
        ramp = np.linspace(0, 30, px)[None, :, None, None]
        frames = (np.arange(n)[:, None, None, None] * 8 + 20 + ramp + np.zeros((1, px, px, 3))).astype(np.uint8)
        streams = dict(episode.streams)
        streams.update({camera: Stream(episode[camera].time_s, frames) for camera in ("cam_wide", "cam_close")})
        out.append(Episode(streams, episode.meta))
    return out


def test_a_store_round_trips_through_a_lerobot_dataset(tmp_path):
    _training_store(tmp_path / "noise.zarr", n_episodes=2, px=32)
    store = _with_numbered_frames(tmp_path / "noise.zarr", tmp_path / "train.zarr")
    out = export_lerobot(store, tmp_path / "lerobot", ft_rate_hz=60.0, ft_window_s=0.1)
    info = json.loads((out / "meta" / "info.json").read_text())
    n = [len(store.episode(e)["action"].data) for e in range(2)]
    assert info["codebase_version"] == "v3.0"
    assert info["fps"] == 30
    assert info["total_frames"] == sum(n)
    ft = info["features"]["observation.environment_state"]
    assert ft["shape"] == [42]
    assert ft["info"]["window_shape"] == [7, 6]  # 60 Hz over 0.1 s: round(60 x 0.1) + 1
    data = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet")
    episodes = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pydict()
    assert episodes["length"] == n
    assert episodes["dataset_to_index"] == [n[0], sum(n)]
    ft_stream = pq.read_table(out / "ft" / "chunk-000" / "file-000.parquet")
    for e in range(2):
        rows = slice(episodes["dataset_from_index"][e], episodes["dataset_to_index"][e])
        arrays = EpisodeArrays.from_store(store, e, actions="target_action")
        window, pad = select_ft(arrays, arrays.image_time_s[:n[e]], WindowSpec(ft_rate_hz=60.0, ft_window_s=0.1))
        exported = np.array(data["observation.environment_state"].to_pylist()[rows]).reshape(-1, 7, 6)
        assert exported.shape == (n[e], 7, 6)
        assert np.allclose(exported, window, atol=1e-5)  # the kit's windows
        assert np.array_equal(np.stack(data["observation.ft_padded"].to_pylist()[rows]), pad.astype(np.float32))
        assert np.allclose(np.stack(data["action"].to_pylist()[rows]), arrays.action, atol=1e-6)
        assert data["frame_index"].to_pylist()[rows] == list(range(n[e]))
        # The native stream alongside, and the frames in the videos at k / fps.
        mine = np.array(ft_stream["episode_index"].to_pylist()) == e
        assert np.allclose(np.stack(ft_stream["ft"].to_pylist())[mine], arrays.ft, atol=1e-5)
    video = read_video(out / "videos" / "observation.images.cam_wide" / "chunk-000" / "file-000.mp4")
    originals = np.concatenate([store.episode(e)["cam_wide"].data[:n[e]] for e in range(2)])
    assert video.shape == originals.shape
    assert np.abs(video.astype(float) - originals).mean() < 2.0  # H.264 at crf 18
    start = int(round(episodes["videos/observation.images.cam_wide/from_timestamp"][1] * 30))
    assert start == n[0]
    with pytest.raises(FileExistsError, match="exists"):
        export_lerobot(store, out)


def test_the_export_carries_what_lerobot_normalizes_splits_and_seeks_by(tmp_path):
    import av
    import pandas as pd

    from manipforce_lite.export import QUANTILES, feature_stats
    from manipforce_lite.files import DIR_MODE

    store = _training_store(tmp_path / "train.zarr", n_episodes=2, px=32)
    out = export_lerobot(store, tmp_path / "lerobot", ft_rate_hz=60.0, ft_window_s=0.1)
    info = json.loads((out / "meta" / "info.json").read_text())
    stats = json.loads((out / "meta" / "stats.json").read_text())
    wanted = {"min", "max", "mean", "std", "count", *QUANTILES}
    numeric = [k for k, f in info["features"].items() if f["dtype"] != "video"]
    assert set(stats) == set(info["features"])
    assert all(set(stats[k]) == wanted for k in stats)
    assert not any(key.endswith("_is_pad") for key in info["features"])  # LeRobot names its own masks so
    for key in numeric:  # every numeric feature: its own shape ((1,) for scalars), counted over every frame
        assert np.shape(stats[key]["q50"]) == tuple(info["features"][key]["shape"])
        assert stats[key]["count"] == [info["total_frames"]]
    camera = stats["observation.images.cam_wide"]
    assert np.shape(camera["mean"]) == (3, 1, 1)
    assert 0.0 <= np.min(camera["q01"]) <= np.max(camera["q99"]) <= 1.0
    assert stats["index"]["max"] == [info["total_frames"] - 1]
    # The task is the index of tasks.parquet, as LeRobot looks it up.
    tasks = pd.read_parquet(out / "meta" / "tasks.parquet")
    assert list(tasks.index) == ["manipulation"]
    assert list(tasks["task_index"]) == [0]
    # Each episode names its metadata file and carries its own stats.
    episodes = pd.read_parquet(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    assert list(episodes["meta/episodes/chunk_index"]) == [0, 0]
    assert list(episodes["meta/episodes/file_index"]) == [0, 0]
    first = len(store.episode(0)["action"].data)
    state = np.stack(pd.read_parquet(out / "data" / "chunk-000" / "file-000.parquet")["observation.state"])
    assert np.allclose(np.stack(episodes["stats/observation.state/mean"][0]), state[:first].mean(axis=0), atol=1e-6)
    assert np.shape(np.stack([np.stack(c) for c in episodes["stats/observation.images.cam_close/std"][1]])) == (3, 1, 1)
    # Every frame a keyframe by default (a random read decodes only its own), or every k-th.
    def keyframes(folder):
        with av.open(str(folder / "videos" / "observation.images.cam_wide" / "chunk-000" / "file-000.mp4")) as video:
            return [frame.key_frame for frame in video.decode(video=0)]

    keys = keyframes(out)
    assert len(keys) == info["total_frames"]
    assert all(keys)
    keys = keyframes(export_lerobot(store, tmp_path / "gop3", keyframe_every=3))
    assert all(keys[::3])
    assert not any(keys[1::3] + keys[2::3])
    # The stats are numpy's (exact quantiles), per element of the feature.
    x = np.random.default_rng(0).normal(size=(50, 4, 3))
    got = feature_stats(x)
    assert np.allclose(got["q10"], np.quantile(x, 0.1, axis=0))
    assert np.allclose(got["std"], x.std(axis=0))
    assert feature_stats(np.arange(5))["q50"] == [2.0]
    assert feature_stats(np.arange(5))["count"] == [5]
    assert out.stat().st_mode & 0o777 == DIR_MODE  # as the user's umask allows, not mkdtemp's 0700
    with pytest.raises(ValueError, match="keyframe_every must be at least 1"):
        export_lerobot(store, tmp_path / "other", keyframe_every=0)


def test_odd_image_sizes_are_refused_before_anything_is_written(tmp_path):
    store = _training_store(tmp_path / "train.zarr", n_episodes=1, px=33)
    with pytest.raises(ValueError, match="H.264 .* needs even sizes"):
        export_lerobot(store, tmp_path / "lerobot")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["train.zarr"]


def test_export_from_the_command_line(tmp_path, capsys):
    from manipforce_lite.cli import main

    _training_store(tmp_path / "train.zarr", n_episodes=1, px=32)
    assert main(["export-lerobot", str(tmp_path / "train.zarr"), str(tmp_path / "lerobot"), "--ft-rate-hz", "30"]) == 0
    info = json.loads((tmp_path / "lerobot" / "meta" / "info.json").read_text())
    assert info["features"]["observation.environment_state"]["info"]["window_shape"] == [2, 6]
    assert "LeRobot v3.0" in capsys.readouterr().out
