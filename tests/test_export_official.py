import datetime as dt

import numpy as np
import pytest
import zarr
from scipy.spatial.transform import Rotation

from manipforce_lite.cli import main
from manipforce_lite.export import built_beside
from manipforce_lite.export_official import export_official_store, milliseconds_to_digits
from manipforce_lite.geometry import (make_transform, matrix_from_rotation_6d, pose7_from_transform,
                                      rotation_6d_from_matrix, transform_from_pose7)
from manipforce_lite.importers import digits_to_milliseconds, read_official_store
from manipforce_lite.processing import TRAINING_SCHEMA
from manipforce_lite.recording import Episode, RecordingStore, Stream


def _moving_store(path, n_episodes=2, px=16):
    """Episodes of a TCP that turns and travels in the tracker's frame (not at its origin), jaws
    that close and open, F/T from shortly before the first frame, the commanded target 1 mm ahead."""
    rng = np.random.default_rng(3)
    store = RecordingStore.create(path, TRAINING_SCHEMA, name="training")
    for e in range(n_episodes):
        t_img = np.arange(0.013, 1.2, 1 / 30)
        t_ft = np.arange(0.0, 1.21, 1 / 200)
        n = len(t_img)
        R0 = Rotation.random(random_state=e).as_matrix()
        spin = [0.3, -0.2, 0.5] if e == 0 else [3.0, 3.0, 0.5]  # the second turns past 180 deg
        R = np.einsum("ij,njk->nik", R0, Rotation.from_rotvec(np.outer(t_img, spin)).as_matrix())
        p = np.array([0.4, -0.1, 0.3]) + np.outer(t_img, [0.02, 0.01, -0.03]) + 0.002 * np.sin(5 * t_img)[:, None]
        T = make_transform(R, p)
        width = 0.04 + 0.035 * np.cos(3 * t_img)
        step_R = np.einsum("nji,njk->nik", R[:-1], R[1:])
        step_p = np.einsum("nji,nj->ni", R[:-1], p[1:] - p[:-1])
        tracked = np.concatenate([step_p, rotation_6d_from_matrix(step_R), width[1:, None]], axis=1)
        commanded = tracked.copy()
        commanded[:, :3] += 0.001
        streams = {"tcp_pose": Stream(t_img, pose7_from_transform(T)), "gripper_width": Stream(t_img, width),
                   "action": Stream(t_img[:-1], tracked), "target_action": Stream(t_img[:-1], commanded),
                   "ft": Stream(t_ft, rng.normal(size=(len(t_ft), 6))),
                   "cam_wide": Stream(t_img, rng.integers(0, 255, (n, px, px, 3), dtype=np.uint8)),
                   "cam_close": Stream(t_img, rng.integers(0, 255, (n, px, px, 3), dtype=np.uint8))}
        store.append(Episode(streams, {"seed": e}))
    return store


def test_milliseconds_and_digit_stamps_round_trip_across_minutes_days_and_years():
    start = int(dt.datetime(2025, 12, 31, 23, 59, 59, tzinfo=dt.timezone.utc).timestamp() * 1000)
    ms = start + np.array([0, 1, 998, 999, 1000, 1001, 61_000, 86_400_000], dtype=np.int64)
    digits = milliseconds_to_digits(ms)
    assert digits[0] == 20251231235959000 and digits[4] == 20260101000000000
    assert np.array_equal(digits_to_milliseconds(digits), ms)


def test_an_export_imports_back_as_the_stores_episodes(tmp_path):
    store = _moving_store(tmp_path / "train.zarr")
    out = export_official_store(store, tmp_path / "release.zarr")
    group = zarr.open_group(str(out), mode="r")
    assert set(group["data"].keys()) == {"handeye_cam_1", "handeye_cam_2", "action", "state", "pose_wrt_start",
                                         "ft_data", "img_timestamps", "ft_timestamps"}
    assert set(group["meta"].keys()) == {"episode_ends", "episode_img_ends", "episode_ft_ends"}
    assert group["data/action"].dtype == np.float32 and group["data/img_timestamps"].dtype == np.float64
    assert group["data/action"].shape[1:] == (8,) and group["data/ft_data"].shape[1:] == (6,)
    n_img = [len(store.stream(e, "cam_wide").time_s) for e in range(len(store))]
    n_ft = [len(store.stream(e, "ft").time_s) for e in range(len(store))]
    assert np.array_equal(group["meta/episode_ends"][:], np.cumsum(n_img))
    assert np.array_equal(group["meta/episode_img_ends"][:], np.cumsum(n_img))
    assert np.array_equal(group["meta/episode_ft_ends"][:], np.cumsum(n_ft))
    widths = np.concatenate([store.stream(e, "gripper_width").data for e in range(len(store))])
    attrs = dict(group["meta"].attrs)
    assert attrs["total_img_steps"] == sum(n_img) and attrs["episodes"] == len(store)
    assert attrs["gripper_open_m"] == widths.max() and attrs["gripper_closed_m"] == widths.min()
    jaws = group["data/action"][:, 7]
    assert jaws.min() == 0.0 and jaws.max() == 1.0  # the store's jaws span the release's states
    # The release's state, as its converter writes it: positions in the tracker's axes, rotations
    # relative to the start, each quaternion in its predecessor's hemisphere; pose_wrt_start the same.
    state, rows = group["data/state"][:], np.r_[0, np.cumsum(n_img)]
    assert np.array_equal(group["data/pose_wrt_start"][:], state)
    for e in range(len(store)):
        T = transform_from_pose7(store.stream(e, "tcp_pose").data)
        mine = state[rows[e]:rows[e + 1]]
        assert np.allclose(mine[:, :3], T[:, :3, 3] - T[0, :3, 3], atol=1e-7)
        assert np.allclose(Rotation.from_quat(mine[:, 3:]).as_matrix(),
                           np.einsum("ji,njk->nik", T[0, :3, :3], T[:, :3, :3]), atol=1e-6)
        assert (np.sum(mine[1:, 3:] * mine[:-1, 3:], axis=1) > 0).all()
    # Each episode's clock starts an hour after the one before.
    assert int(group["data/ft_timestamps"][n_ft[0]]) == 20260101010000000
    imported = read_official_store(out)  # the widths from the export's attributes
    assert len(imported) == len(store)
    for e, episode in enumerate(imported):
        original = store.episode(e)
        for camera in ("cam_wide", "cam_close"):
            assert np.array_equal(episode[camera].data, original[camera].data)
        # Stamps to the millisecond, stored as float64 digits (multiples of 4 ms), spread again on import.
        t0 = min(original["cam_wide"].time_s[0], original["ft"].time_s[0])
        assert np.abs(episode["cam_wide"].time_s - (original["cam_wide"].time_s - t0)).max() < 0.0025
        assert np.abs(episode["ft"].time_s - (original["ft"].time_s - t0)).max() < 0.0025
        assert np.allclose(episode["ft"].data, original["ft"].data, rtol=1e-6, atol=1e-6)
        assert np.allclose(episode["gripper_width"].data, original["gripper_width"].data, atol=1e-7)
        # The trajectory comes back in the start frame: T_0^-1 T_i.
        T = transform_from_pose7(original["tcp_pose"].data)
        relative = np.einsum("ij,njk->nik", np.linalg.inv(T[0]), T)
        back = transform_from_pose7(episode["tcp_pose"].data)
        assert np.abs(back[:, :3, 3] - relative[:, :3, 3]).max() < 1e-6
        assert np.abs(back[:, :3, :3] - relative[:, :3, :3]).max() < 1e-6
        # The actions are the store's tracked steps, the width the next frame's.
        assert np.abs(episode["action"].data - original["action"].data).max() < 1e-6


def test_commanded_steps_are_exported_when_asked_for(tmp_path):
    store = _moving_store(tmp_path / "train.zarr", n_episodes=1)
    out = export_official_store(store, tmp_path / "release.zarr", actions="commanded")
    action = zarr.open_group(str(out), mode="r")["data/action"][:]
    commanded = store.episode(0)["target_action"].data
    assert np.allclose(action[:-1, :3], commanded[:, :3], atol=1e-7)
    assert np.allclose(Rotation.from_quat(action[:-1, 3:7]).as_matrix(), matrix_from_rotation_6d(commanded[:, 3:9]),
                       atol=1e-6)
    assert np.array_equal(action[-1, :7], [0, 0, 0, 0, 0, 0, 1])  # the last frame's step: the identity
    width = store.episode(0)["gripper_width"].data
    assert np.allclose(action[:, 7], (width - width.min()) / (width.max() - width.min()), atol=1e-6)


def test_bad_input_names_the_episode_and_the_stream_and_writes_nothing(tmp_path):
    store = _moving_store(tmp_path / "train.zarr", n_episodes=2)
    broken = RecordingStore.create(tmp_path / "broken.zarr", TRAINING_SCHEMA, name="training")
    broken.append(store.episode(0))
    second = store.episode(1)
    commanded = second["target_action"].data.copy()
    commanded[4, 3:9] = [1.0, 0, 0, 1.0, 0, 0]  # two equal columns: no rotation
    broken.append(Episode({**second.streams, "target_action": Stream(second["target_action"].time_s, commanded)},
                          second.meta))
    with pytest.raises(ValueError, match=r"broken\.zarr, episode 1, stream 'target_action': r6 at index \(4,\)"):
        export_official_store(broken, tmp_path / "out.zarr", actions="commanded")
    assert not (tmp_path / "out.zarr").exists() and not list(tmp_path.glob(".out.zarr.*"))
    no_jaws = RecordingStore.create(tmp_path / "no_jaws.zarr", TRAINING_SCHEMA, name="training")
    no_jaws.append(Episode({k: v for k, v in second.streams.items() if k != "gripper_width"}, second.meta))
    with pytest.raises(ValueError, match=r"no_jaws\.zarr, episode 0: stream 'gripper_width' missing"):
        export_official_store(no_jaws, tmp_path / "out.zarr")
    with pytest.raises(ValueError, match="actions must be"):
        export_official_store(store, tmp_path / "out.zarr", actions="target")
    with pytest.raises(ValueError, match="longer than episode_gap_s"):
        export_official_store(store, tmp_path / "out.zarr", episode_gap_s=1.0)
    export_official_store(store, tmp_path / "out.zarr")
    with pytest.raises(FileExistsError):
        export_official_store(store, tmp_path / "out.zarr")
    late = tmp_path / "late.zarr"  # made while the export is written: kept, and the export is not renamed onto it
    with pytest.raises(FileExistsError, match="appeared while"):
        with built_beside(late):
            late.mkdir()
    assert late.is_dir() and not any(late.iterdir()) and not list(tmp_path.glob(".late.zarr.*"))
    with pytest.raises(ValueError, match="timezone-aware"):
        export_official_store(store, tmp_path / "naive.zarr", start=dt.datetime(2026, 1, 1))
    with pytest.raises(ValueError, match=r"episodes \[2\] not among its 2"):
        export_official_store(store, tmp_path / "none.zarr", episodes=[2])


def test_some_episodes_at_given_widths(tmp_path):
    store = _moving_store(tmp_path / "train.zarr", n_episodes=2)
    out = export_official_store(store, tmp_path / "release.zarr", episodes=[1], gripper_open_m=0.08)
    (episode,) = read_official_store(out)
    assert np.array_equal(episode["cam_close"].data, store.episode(1)["cam_close"].data)
    assert np.allclose(episode["gripper_width"].data, store.episode(1)["gripper_width"].data, atol=1e-7)
    attrs = dict(zarr.open_group(str(out), mode="r")["meta"].attrs)
    assert attrs["gripper_open_m"] == 0.08 and attrs["gripper_closed_m"] == store.episode(1)["gripper_width"].data.min()


def test_the_command_line_exports_a_store(tmp_path, capsys):
    _moving_store(tmp_path / "train.zarr", n_episodes=1)
    store = RecordingStore.open(tmp_path / "train.zarr")
    assert main(["export-official", str(tmp_path / "train.zarr"), str(tmp_path / "release.zarr"),
                 "--actions", "commanded"]) == 0
    assert "1 episode(s)" in capsys.readouterr().out
    action = zarr.open_group(str(tmp_path / "release.zarr"), mode="r")["data/action"][:]
    assert np.allclose(action[:-1, :3], store.episode(0)["target_action"].data[:, :3], atol=1e-7)  # commanded
    assert len(read_official_store(tmp_path / "release.zarr")) == 1
