import datetime as dt

import numcodecs
import numpy as np
import pytest
import zarr
from scipy.spatial.transform import Rotation

from manipforce_lite.geometry import integrate_pose_deltas, matrix_from_rotation_6d, transform_from_pose7
from manipforce_lite.importers import digits_to_milliseconds, digits_to_seconds, import_official_store
from manipforce_lite.recording import RecordingStore
from manipforce_lite.windowing import EpisodeArrays, WindowSpec, window_index


def _stamp_digits(start: dt.datetime, offsets_ms) -> np.ndarray:
    """YYYYMMDDHHMMSSmmm stamps as the release writes them: strftime('%Y%m%d_%H%M%S_%f')[:-3],
    underscores removed, then stored as float64 (which rounds them to multiples of 4)."""
    moments = [start + dt.timedelta(milliseconds=float(ms)) for ms in offsets_ms]
    return np.array([float(m.strftime("%Y%m%d_%H%M%S_%f")[:-3].replace("_", "")) for m in moments])


def _recording(rng, n_img, n_ft, start, ft_step_ms=5.0):
    """One demonstration: a world trajectory at 30 Hz, binary gripper states, F/T and stamps."""
    t = np.arange(n_img)
    p = np.array([0.4, -0.1, 0.3]) + np.cumsum(rng.normal(size=(n_img, 3)) * 0.003, axis=0)
    R = Rotation.from_rotvec(rng.normal(size=3) * 0.8) * Rotation.from_rotvec(np.cumsum(rng.normal(size=(n_img, 3)) * 0.02, axis=0))
    gripper = (t < n_img // 2).astype(float)  # open, then closed
    return {"p": p, "R": R.as_matrix(), "gripper": gripper,
            "cam_1": rng.integers(0, 255, (n_img, 8, 10, 3), dtype=np.uint8),
            "cam_2": rng.integers(0, 255, (n_img, 6, 8, 3), dtype=np.uint8),
            "ft": rng.normal(size=(n_ft, 6)),
            "img_stamps": _stamp_digits(start, t * 33.3 + 10), "ft_stamps": _stamp_digits(start, np.arange(n_ft) * ft_step_ms)}


def _write_release_store(path, recordings):
    """A store as the release's converter (scripts/processing/change_to_zarr.py) writes one,
    array by array: groups data/ and meta/, float32 poses, actions and F/T, float64 digit stamps,
    int64 cumulative ends, the meta attributes."""
    blosc = lambda level: numcodecs.Blosc(cname="zstd", clevel=level)  # noqa: E731
    root = zarr.open_group(str(path), mode="w", zarr_format=2)
    data, meta = root.create_group("data"), root.create_group("meta")
    columns = {k: [] for k in ("handeye_cam_1", "handeye_cam_2", "action", "state", "pose_wrt_start", "ft_data",
                               "img_timestamps", "ft_timestamps")}
    for r in recordings:
        p, R = r["p"], r["R"]
        q_rel = Rotation.from_matrix(np.einsum("ji,njk->nik", R[0], R)).as_quat()  # R_0^-1 R_i, x y z w
        state = np.concatenate([p - p[0], q_rel], axis=1)  # positions: differences in tracker axes
        step_p = np.einsum("nji,nj->ni", R[:-1], p[1:] - p[:-1])  # R_i^T (p_i+1 - p_i)
        step_q = Rotation.from_matrix(np.einsum("nji,njk->nik", R[:-1], R[1:])).as_quat()
        action = np.concatenate([np.concatenate([step_p, step_q], axis=1), [[0, 0, 0, 0, 0, 0, 1.0]]])
        action = np.concatenate([action, r["gripper"][:, None]], axis=1)
        for key, values in (("handeye_cam_1", r["cam_1"]), ("handeye_cam_2", r["cam_2"]), ("action", action),
                            ("state", state), ("pose_wrt_start", state), ("ft_data", r["ft"]),
                            ("img_timestamps", r["img_stamps"]), ("ft_timestamps", r["ft_stamps"])):
            columns[key].append(values)
    for key, chunk, level, dtype in (("handeye_cam_1", 32, 3, "uint8"), ("handeye_cam_2", 32, 3, "uint8"),
                                     ("action", 10, 5, "float32"), ("state", 10, 5, "float32"),
                                     ("pose_wrt_start", 10, 5, "float32"), ("ft_data", 100, 5, "float32"),
                                     ("img_timestamps", 100, 5, "float64"), ("ft_timestamps", 100, 5, "float64")):
        values = np.concatenate(columns[key]).astype(dtype)
        data.create_array(key, data=values, chunks=(chunk, *values.shape[1:]), compressors=blosc(level))
    img_ends = np.cumsum([len(r["img_stamps"]) for r in recordings]).astype(np.int64)
    ft_ends = np.cumsum([len(r["ft_stamps"]) for r in recordings]).astype(np.int64)
    for key, values in (("episode_ends", img_ends), ("episode_img_ends", img_ends), ("episode_ft_ends", ft_ends)):
        meta.create_array(key, data=values)
    meta.attrs.update({"total_img_steps": int(img_ends[-1]), "total_ft_steps": int(ft_ends[-1]),
                       "episodes": len(recordings), "episode_gripping_biases": [[0.1] * 6 for _ in recordings]})
    return root


@pytest.fixture
def release(tmp_path):
    rng = np.random.default_rng(0)
    recordings = [_recording(rng, 12, 70, dt.datetime(2025, 5, 4, 17, 31, 16, 860_000)),
                  # Across :59.998 of the last second of a day, where float64 stamps read :60.
                  _recording(rng, 9, 55, dt.datetime(2025, 12, 31, 23, 59, 59, 998_000)),
                  # A 500 Hz F/T stream: float64 stamps 4 ms apart cannot tell its samples apart.
                  _recording(rng, 10, 150, dt.datetime(2025, 5, 4, 18, 0, 0, 1_000), ft_step_ms=2.0)]
    _write_release_store(tmp_path / "release.zarr", recordings)
    return tmp_path / "release.zarr", recordings


def test_digit_timestamps():
    assert digits_to_seconds(np.array([20250314120000123]))[0] % 60 == pytest.approx(0.123)
    two = digits_to_milliseconds(np.array([20251231235959999, 20260101000000004], dtype=np.int64))
    assert two[1] - two[0] == 5  # exact, across the new year
    rounded = digits_to_milliseconds(np.array([20250504173159998.0, 20250504173159999.0]))  # both read ...60000.0
    assert np.array_equal(rounded, digits_to_milliseconds(np.array([20250504173200000]))[[0, 0]])
    with pytest.raises(ValueError, match=r"ts\[0\] .* is not a YYYYMMDDHHMMSSmmm stamp"):
        digits_to_seconds(np.array([20251340000000000]), "ts")
    with pytest.raises(ValueError, match="regenerated from 0"):
        digits_to_seconds(np.arange(3) * 5.0)


def test_the_release_layout_imports_exactly(release, tmp_path):
    path, recordings = release
    store = import_official_store(path, tmp_path / "kit.zarr", gripper_open_m=0.08)
    assert len(store) == 3
    assert store.validate() == []
    for e, r in enumerate(recordings):
        ep = store.episode(e)
        assert np.array_equal(ep["cam_wide"].data, r["cam_1"])
        assert np.array_equal(ep["cam_close"].data, r["cam_2"])
        assert np.allclose(ep["ft"].data, r["ft"], atol=1e-6)  # float32 in the release
        assert len(ep["ft"]) == len(r["ft_stamps"])
        assert np.all(np.diff(ep["ft"].time_s) > 0)
        assert abs(ep.meta["timestamp_resolution_s"] - 0.004) < 1e-12
        assert ep.meta["ft_gripping_bias_subtracted"] == [0.1] * 6
        # Stamps to the 4 ms float64 holds: frames 33.3 ms apart, F/T 5 ms (or 2 ms) apart.
        assert np.allclose(np.diff(ep["cam_wide"].time_s), 0.0333, atol=0.0045)
        ft_step = 0.002 if e == 2 else 0.005
        assert np.allclose(np.diff(ep["ft"].time_s).mean(), ft_step, rtol=0.05)
        # The trajectory in the start frame, R_0^T (p - p_0) and R_0^T R, from state and the actions' steps.
        T = transform_from_pose7(ep["tcp_pose"].data)
        R0 = r["R"][0]
        assert np.allclose(T[:, :3, 3], (r["p"] - r["p"][0]) @ R0, atol=1e-6)
        assert np.allclose(T[:, :3, :3], np.einsum("ji,njk->nik", R0, r["R"]), atol=1e-6)
        # ... consistent with the actions: integrated from the first pose they retrace it.
        a = ep["action"].data
        p, R = integrate_pose_deltas(T[0, :3, 3], T[0, :3, :3], a[:, :3], matrix_from_rotation_6d(a[:, 3:9]))
        assert np.allclose(p, T[:, :3, 3], atol=1e-5)
        assert np.allclose(R, T[:, :3, :3], atol=1e-5)
        # The binary gripper state as an opening in metres, the one after each step.
        assert np.array_equal(ep["gripper_width"].data, 0.08 * r["gripper"])
        assert np.array_equal(a[:, 9], 0.08 * r["gripper"][1:])
    # Across midnight at :59.998: one clock, no jump.
    assert np.all(np.diff(store.episode(1)["cam_wide"].time_s) < 0.04)
    # An imported episode windows like a simulated one.
    assert len(window_index([EpisodeArrays.from_episode(store.episode(0))], WindowSpec())) > 0


@pytest.mark.parametrize("ends, message", [
    ([12, 9, 31], "meta/episode_ends: episode 1 ends at row 9, before its start 12 (decreasing ends)"),
    ([12, 12, 31], "meta/episode_ends: episode 1 is empty"),
    ([12, 21, 40], "the last episode ends at row 40, but the data hold 31 rows (past the data)"),
    ([12, 21, 30], "the last episode ends at row 30, but the data hold 31 rows (short of the data)"),
])
def test_bad_episode_ends_name_the_array_and_the_episode(release, tmp_path, ends, message):
    path, _ = release
    group = zarr.open_group(str(path), mode="a")
    group["meta/episode_ends"][:] = np.array(ends, dtype=np.int64)
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        import_official_store(path, tmp_path / "kit.zarr")
    assert not (tmp_path / "kit.zarr").exists()  # nothing written


def test_ft_ends_that_cut_another_episode_are_refused(release, tmp_path):
    path, _ = release
    group = zarr.open_group(str(path), mode="a")
    group["meta/episode_ft_ends"][:] = np.array([100, 125, 275], dtype=np.int64)  # episode 0 takes 30 of episode 1's
    with pytest.raises(ValueError, match=r"episode 0: its F/T ends .* s after its images \(more than 3 frames\): "
                                         r"do meta/episode_ft_ends and meta/episode_ends"):
        import_official_store(path, tmp_path / "kit.zarr")
    assert not (tmp_path / "kit.zarr").exists()


def test_the_command_line_imports_a_release_store(release, tmp_path, capsys):
    from manipforce_lite.cli import main

    path, recordings = release
    assert main(["import", str(path), str(tmp_path / "kit.zarr"), "--gripper-open-m", "0.06"]) == 0
    assert f"kit.zarr: {len(recordings)} episodes of {path}" in capsys.readouterr().out
    store = RecordingStore.open(tmp_path / "kit.zarr")
    assert len(store) == 3
    assert store.stream(0, "gripper_width").data.max() == pytest.approx(0.06)


def test_stamps_going_back_are_refused(release, tmp_path):
    path, _ = release
    group = zarr.open_group(str(path), mode="a")
    stamps = group["data/ft_timestamps"][:]
    stamps[75] = stamps[70]  # episode 1's sixth F/T sample, earlier than its fifth
    group["data/ft_timestamps"][:] = stamps
    with pytest.raises(ValueError, match=r"episode 1, data/ft_timestamps: stamp 5 .* is earlier than stamp 4"):
        import_official_store(path, tmp_path / "kit.zarr")


def test_not_the_release_layout(tmp_path):
    flat = zarr.open_group(str(tmp_path / "flat.zarr"), mode="w", zarr_format=2)
    flat.create_array("handeye_cam_1", data=np.zeros((3, 2, 2, 3), np.uint8))
    with pytest.raises(ValueError, match=r"missing .*the release keeps its arrays under data/"):
        import_official_store(tmp_path / "flat.zarr", tmp_path / "out.zarr")


def test_the_extending_guides_dataset_format_trains(tmp_path, monkeypatch):
    from pathlib import Path

    from manipforce_lite.recording import RecordingStore

    text = (Path(__file__).parents[1] / "docs" / "extending.md").read_text()
    section = text.split("## A dataset format\n", 1)[1].split("\n## ", 1)[0]
    monkeypatch.chdir(tmp_path)  # the guide writes my_rig.zarr and runs/ where it runs
    namespace = {}
    for block in section.split("```python\n")[1:]:
        exec(block.split("\n```", 1)[0], namespace)
    store = RecordingStore.open(tmp_path / "my_rig.zarr")
    assert len(store) == 3
    assert store.meta(0)["task"] == "my_task"
    policy, history = namespace["policy"], namespace["history"]
    assert policy.config.n_ft == 101
    assert policy.config.image_px == 64
    assert len(history["loss"]) == 2
    assert (tmp_path / "runs" / "my_rig_fmt" / "policy" / "config.json").exists()
