import json

import numpy as np
import pytest

import manipforce_lite.recording as rec
from manipforce_lite.recording import Episode, RecordingError, RecordingStore, Stream


def _episode(seed=0, n_ft=50, n_cam=8):
    rng = np.random.default_rng(seed)
    return Episode({
        "ft_raw": Stream(np.arange(n_ft) * 0.005 + 0.001, rng.normal(size=(n_ft, 6))),
        "cam_wide": Stream(np.arange(n_cam) / 30 + 0.01, rng.integers(0, 255, (n_cam, 8, 8, 3), dtype=np.uint8)),
        "tracker": Stream(np.arange(n_cam) / 30, np.where(rng.random((n_cam, 1)) < 0.2, np.nan, rng.normal(size=(n_cam, 8)))),
    }, {"kind": "demonstration", "seed": seed, "success": bool(seed % 2)})


def test_round_trip_keeps_every_stream_and_clock(tmp_path):
    store = RecordingStore.create(tmp_path / "s.zarr")
    episodes = [_episode(0), _episode(1, n_ft=30, n_cam=5)]
    for ep in episodes:
        store.append(ep)
    reopened = RecordingStore.open(tmp_path / "s.zarr")
    assert len(reopened) == 2
    assert reopened.meta(1)["seed"] == 1
    for i, ep in enumerate(episodes):
        back = reopened.episode(i)
        for name, stream in ep.streams.items():
            assert np.array_equal(back[name].time_s, stream.time_s)
            assert np.array_equal(back[name].data, stream.data, equal_nan=True)
    # One stream of one episode, without the others.
    assert reopened.stream(1, "ft_raw").data.shape == (30, 6)
    assert reopened.validate() == []


def test_validation_names_stream_and_index(tmp_path):
    store = RecordingStore.create(tmp_path / "s.zarr")
    ep = _episode()
    t = ep["ft_raw"].time_s.copy()
    t[7] = t[6]
    bad = Episode({**ep.streams, "ft_raw": Stream(t, ep["ft_raw"].data)}, ep.meta)
    with pytest.raises(RecordingError, match=r"stream 'ft_raw': timestamps not increasing at index 7"):
        store.append(bad)
    data = ep["ft_raw"].data.copy()
    data[3, 2] = np.nan
    with pytest.raises(RecordingError, match=r"stream 'ft_raw': non-finite sample at index 3"):
        store.append(Episode({"ft_raw": Stream(ep["ft_raw"].time_s, data)}))
    with pytest.raises(RecordingError, match="unknown stream 'sonar'"):
        store.append(Episode({"sonar": Stream(np.arange(3.0), np.zeros(3))}))
    with pytest.raises(RecordingError, match=r"stream 'ft_raw': 50 timestamps for 49 samples"):
        store.append(Episode({"ft_raw": Stream(ep["ft_raw"].time_s, ep["ft_raw"].data[:49])}))
    with pytest.raises(RecordingError, match=r"stream 'imu': samples of shape \(3,\), expected \(6,\)"):
        store.append(Episode({"imu": Stream(np.arange(3.0), np.zeros((3, 3)))}))
    with pytest.raises(RecordingError, match="new episode: the episode has no streams"):
        store.append(Episode({}))
    with pytest.raises(RecordingError, match=r"stream 'imu': no samples"):
        store.append(Episode({**ep.streams, "imu": Stream(np.zeros(0), np.zeros((0, 6)))}))
    assert len(store) == 0  # nothing half-written was committed
    store.append(ep)
    with pytest.raises(RecordingError, match=r"samples of shape \(4, 4, 3\), the store holds \(8, 8, 3\)"):
        store.append(Episode({"cam_wide": Stream(np.arange(2.0), np.zeros((2, 4, 4, 3), np.uint8))}))


def test_two_writers_never_lose_each_others_episodes(tmp_path):
    RecordingStore.create(tmp_path / "s.zarr")
    early, late = RecordingStore.open(tmp_path / "s.zarr"), RecordingStore.open(tmp_path / "s.zarr")
    assert early.append(_episode(0)) == 0
    assert late.append(_episode(1, n_ft=30, n_cam=5)) == 1  # its index was stale: it reads the committed one first
    assert early.append(_episode(2)) == 2
    store = RecordingStore.open(tmp_path / "s.zarr")
    assert [store.meta(i)["seed"] for i in range(3)] == [0, 1, 2]
    assert store.validate() == []
    for i, n_ft in enumerate((50, 30, 50)):
        assert np.array_equal(store.stream(i, "ft_raw").data, _episode(i, n_ft=n_ft, n_cam=8 if n_ft == 50 else 5)["ft_raw"].data)


def test_two_writers_recording_one_seed_commit_it_once(tmp_path):
    RecordingStore.create(tmp_path / "s.zarr")
    first, second = RecordingStore.open(tmp_path / "s.zarr"), RecordingStore.open(tmp_path / "s.zarr")
    # Both looked before either appended (as two collect processes do): the lock decides.
    assert first.append(_episode(3), unless_present=("kind", "seed")) == 0
    assert second.append(_episode(3), unless_present=("kind", "seed")) == 0
    assert second.append(_episode(4), unless_present=("kind", "seed")) == 1
    assert [RecordingStore.open(tmp_path / "s.zarr").meta(i)["seed"] for i in range(2)] == [3, 4]


def test_validate_finds_episodes_sharing_rows(tmp_path):
    path = tmp_path / "s.zarr"
    store = RecordingStore.create(path)
    store.append(_episode(0, n_ft=40))
    store.append(_episode(1, n_ft=40))
    index = json.loads((path / "index.json").read_text())
    index["episodes"][1]["streams"]["ft_raw"] = [0, 40]  # episode 0's rows: each episode reads as valid alone
    (path / "index.json").write_text(json.dumps(index))
    assert RecordingStore.open(path).validate() == [f"{path}: episodes 0 and 1 share rows 0-40 of stream 'ft_raw'"]


def test_a_crash_mid_append_loses_that_episode_only(tmp_path, monkeypatch):
    path = tmp_path / "s.zarr"
    store = RecordingStore.create(path)
    store.append(_episode(0))

    def crash(*args, **kwargs):
        raise KeyboardInterrupt("power cut")

    monkeypatch.setattr(rec, "write_json_atomic", crash)
    with pytest.raises(KeyboardInterrupt):
        store.append(_episode(1))  # rows written, index not
    monkeypatch.undo()
    reopened = RecordingStore.open(path)
    assert len(reopened) == 1
    assert reopened.validate() == []
    reopened.append(_episode(2))  # overwrites the orphaned rows
    assert len(reopened) == 2
    assert np.array_equal(reopened.stream(1, "ft_raw").data, _episode(2)["ft_raw"].data)
    assert np.array_equal(reopened.stream(0, "ft_raw").data, _episode(0)["ft_raw"].data)


def test_truncated_and_corrupt_stores_give_clear_errors(tmp_path):
    import zarr

    path = tmp_path / "s.zarr"
    store = RecordingStore.create(path)
    store.append(_episode(0, n_ft=40))
    store.append(_episode(1, n_ft=40))
    zarr.open_array(str(path / "streams" / "ft_raw" / "data"), mode="a").resize((60, 6))  # lose rows
    reopened = RecordingStore.open(path)
    assert np.array_equal(reopened.stream(0, "ft_raw").data, _episode(0, n_ft=40)["ft_raw"].data)
    with pytest.raises(RecordingError, match=r"ft_raw/data: holds 60 rows, episode 1 needs rows 40-80"):
        reopened.episode(1)
    problems = reopened.validate()
    assert len(problems) == 1
    assert "episode 1" in problems[0]
    with pytest.raises(RecordingError, match="has no stream 'imu'"):
        reopened.stream(0, "imu")
    (path / "index.json").write_text("{not json")
    with pytest.raises(RecordingError, match=r"index.json: corrupt index"):
        RecordingStore.open(path)
    with pytest.raises(RecordingError, match="not a recording store"):
        RecordingStore.open(tmp_path / "nowhere.zarr")


def test_create_refuses_to_overwrite(tmp_path):
    RecordingStore.create(tmp_path / "s.zarr")
    with pytest.raises(FileExistsError):
        RecordingStore.create(tmp_path / "s.zarr")
    assert RecordingStore.create(tmp_path / "s.zarr", exist_ok=True).schema_name == "raw"
    index = json.loads((tmp_path / "s.zarr" / "index.json").read_text())
    assert index == {"schema_version": 1, "episodes": []}


def test_fingerprint_changes_with_the_recordings(tmp_path):
    from manipforce_lite.recording import Episode, Stream

    a = RecordingStore.create(tmp_path / "a.zarr")
    empty = a.fingerprint()
    assert RecordingStore.create(tmp_path / "b.zarr").fingerprint() == empty  # same content, same print
    a.append(Episode({"ft_raw": Stream(np.arange(3) / 200, np.zeros((3, 6)))}, {"seed": 1}))
    assert a.fingerprint() != empty
    assert RecordingStore.open(tmp_path / "a.zarr").fingerprint() == a.fingerprint()
