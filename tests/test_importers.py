import numpy as np
import pytest
import zarr
from scipy.spatial.transform import Rotation

from manipforce_lite.geometry import matrix_from_rotation_6d
from manipforce_lite.importers import digits_to_milliseconds, digits_to_seconds, import_official_store
from manipforce_lite.windowing import EpisodeArrays, WindowSpec, window_index


def _digits(start: str, offsets_ms) -> np.ndarray:
    """Digit timestamps from a YYYYMMDDHHMMSS start plus millisecond offsets."""
    import datetime as dt

    t0 = dt.datetime.strptime(start, "%Y%m%d%H%M%S")
    return np.array([int((t0 + dt.timedelta(milliseconds=int(ms))).strftime("%Y%m%d%H%M%S") +
                         f"{(t0 + dt.timedelta(milliseconds=int(ms))).microsecond // 1000:03d}") for ms in offsets_ms],
                    dtype=np.int64)


def _write_official(path, rng):
    lengths, ft_lengths = [12, 9], [70, 55]
    g = zarr.open_group(str(path), mode="w", zarr_format=2)
    n, m = sum(lengths), sum(ft_lengths)
    g.create_array("handeye_cam_1", data=rng.integers(0, 255, (n, 6, 8, 3), dtype=np.uint8))
    g.create_array("handeye_cam_2", data=rng.integers(0, 255, (n, 6, 8, 3), dtype=np.uint8))
    quats = Rotation.from_rotvec(rng.normal(size=(n, 3)) * 0.05).as_quat()  # x y z w
    g.create_array("action", data=np.concatenate([rng.normal(size=(n, 3)) * 0.002, quats, rng.uniform(0, 0.08, (n, 1))], axis=1))
    img = np.concatenate([_digits("20250314235959", np.arange(k) * 33 + 10) for k in lengths])  # crosses midnight
    ft = np.concatenate([_digits("20250314235959", np.arange(k) * 5) for k in ft_lengths])
    g.create_array("img_timestamps", data=img)
    g.create_array("ft_timestamps", data=ft)
    g.create_array("ft_data", data=rng.normal(size=(m, 6)))
    g.create_array("meta/episode_ends", data=np.cumsum(lengths))
    g.create_array("meta/episode_ft_ends", data=np.cumsum(ft_lengths))
    return g, lengths, ft_lengths


def test_digit_timestamps():
    assert digits_to_seconds(np.array([20250314120000123]))[0] % 60 == pytest.approx(0.123)
    two = digits_to_milliseconds(np.array([20251231235959999, 20260101000000004], dtype=np.int64))
    assert two[1] - two[0] == 5  # exact, across the new year
    with pytest.raises(ValueError, match="timestamp 0"):
        digits_to_seconds(np.array([20251340000000000]))


def test_official_layout_imports_exactly(tmp_path):
    rng = np.random.default_rng(0)
    g, lengths, ft_lengths = _write_official(tmp_path / "official.zarr", rng)
    store = import_official_store(tmp_path / "official.zarr", tmp_path / "kit.zarr")
    assert len(store) == 2 and store.validate() == []
    ep = store.episode(1)
    assert len(ep["cam_wide"]) == lengths[1] and len(ep["ft"]) == ft_lengths[1]
    assert np.allclose(np.diff(ep["cam_wide"].time_s), 0.033) and np.allclose(np.diff(ep["ft"].time_s), 0.005)
    assert ep["ft"].time_s[0] == 0.0 and ep["cam_wide"].time_s[0] == pytest.approx(0.010)
    assert np.array_equal(ep["cam_close"].data, g["handeye_cam_2"][lengths[0]:])
    raw = g["action"][lengths[0]:]
    assert np.allclose(ep["action"].data[:, :3], raw[:-1, :3])
    assert np.allclose(matrix_from_rotation_6d(ep["action"].data[:, 3:9]), Rotation.from_quat(raw[:-1, 3:7]).as_matrix())
    assert np.allclose(ep["action"].data[:, 9], raw[:-1, 7])
    # The imported episode windows like a simulated one.
    arrays = EpisodeArrays.from_episode(ep)
    assert len(window_index([arrays], WindowSpec())) > 0


def test_not_the_official_layout(tmp_path):
    zarr.open_group(str(tmp_path / "other.zarr"), mode="w", zarr_format=2).create_array("x", data=np.zeros(3))
    with pytest.raises(ValueError, match="not in the official layout, missing"):
        import_official_store(tmp_path / "other.zarr", tmp_path / "out.zarr")
