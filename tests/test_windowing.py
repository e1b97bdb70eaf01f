import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from manipforce_lite.processing import TRAINING_SCHEMA
from manipforce_lite.recording import Episode, RecordingStore, Stream
from manipforce_lite.windowing import (EpisodeArrays, Normalizer, WindowDataset, WindowSpec, action_chunk,
                                       image_indices, select_ft, split_episodes, window_index)


def _clock(rng, duration, rate, jitter, drop):
    t = rng.uniform(0, 1 / rate) + np.arange(int(duration * rate)) / rate + rng.normal(size=int(duration * rate)) * jitter
    t = np.sort(t[(rng.random(len(t)) >= drop) & (t > 0)])
    return t[np.concatenate([[True], np.diff(t) > 1e-6])]


def _episode(seed, duration=1.0, n_img_px=4):
    rng = np.random.default_rng(seed)
    t_img = _clock(rng, duration, 30.0, 0.002, 0.05)
    t_ft = _clock(rng, duration, 200.0, 0.0002, 0.0)
    ft = np.repeat(t_ft[:, None], 6, axis=1)  # each sample carries its own timestamp
    action = rng.normal(size=(len(t_img) - 1, 10))
    images = {"cam_wide": rng.integers(0, 255, (len(t_img), n_img_px, n_img_px, 3), dtype=np.uint8)}
    return EpisodeArrays(t_img, images, t_ft, ft, action, f"synthetic {seed}")


@pytest.mark.parametrize("rate, n_ft", [(30, 2), (60, 3), (120, 5), (200, 8)])
def test_ft_window_sizes_match_the_paper(rate, n_ft):
    assert WindowSpec(ft_rate_hz=rate).n_ft == n_ft


@settings(max_examples=25)
@given(st.integers(0, 10_000), st.sampled_from([30.0, 60.0, 120.0, 200.0]), st.booleans())
def test_windows_never_use_future_samples(seed, rate, antialias):
    arrays = _episode(seed)
    spec = WindowSpec(ft_rate_hz=rate, antialias=antialias)
    index = window_index([arrays], spec)
    anchors = index[:, 1]
    t_anchor = arrays.image_time_s[anchors]
    window, padded = select_ft(arrays, t_anchor, spec)
    assert window.shape == (len(anchors), spec.n_ft, 6)
    # Values are timestamps: a sample (or a mean of samples) from the future would exceed the anchor.
    assert np.all(window[..., 0] <= t_anchor[:, None] + 1e-12)
    # Unpadded samples stand for their slot's time: at or before it, within one native period
    # (decimation) or inside the boxcar (anti-aliasing).
    tau = t_anchor[:, None] + (np.arange(spec.n_ft) - (spec.n_ft - 1)) / rate
    ok = ~padded
    assert np.all(window[..., 0][ok] <= tau[ok] + 1e-12)
    assert np.all(window[..., 0][ok] > tau[ok] - 1 / rate - 0.006)
    frames, repeated = image_indices(anchors, spec)
    assert np.all(frames <= anchors[:, None])
    assert np.all(frames >= 0)
    assert np.array_equal(repeated, (anchors[:, None] + [-1, 0]) < 0)


@pytest.mark.parametrize("rate", [30.0, 200.0])
def test_a_longer_ft_window_reaches_back_before_the_frames(rate):
    arrays = _episode(3)
    paper, long = WindowSpec(ft_rate_hz=rate), WindowSpec(ft_rate_hz=rate, ft_window_s=0.3)
    assert long.n_ft == int(round(0.3 * rate)) + 1
    assert long.n_ft_frames == paper.n_ft == paper.n_ft_frames
    anchors = arrays.image_time_s[[15, 20, 25]]
    window, padded = select_ft(arrays, anchors, long)
    assert not padded.any()
    # Its last samples are the paper's window; its first is about 0.3 s before the anchor.
    np.testing.assert_array_equal(window[:, -paper.n_ft:], select_ft(arrays, anchors, paper)[0])
    assert np.all(np.abs(window[:, 0, 0] - (anchors - 0.3)) < 1 / rate + 0.006)
    with pytest.raises(ValueError, match="at least the observed frames' span"):
        WindowSpec(ft_window_s=0.01)


def test_decimation_and_antialiasing_differ_only_below_the_native_rate():
    arrays = _episode(1)
    anchors = arrays.image_time_s[10:20]
    native = [select_ft(arrays, anchors, WindowSpec(ft_rate_hz=200, antialias=a))[0] for a in (True, False)]
    assert np.array_equal(*native)
    low = [select_ft(arrays, anchors, WindowSpec(ft_rate_hz=30, antialias=a))[0] for a in (True, False)]
    assert not np.array_equal(*low)
    # Anti-aliased at 30 Hz: the mean of the samples in the last 1/30 s, about 1/60 s before tau.
    tau = anchors[:, None] + np.array([-1 / 30, 0])
    assert np.allclose(low[0][..., 0], tau - 1 / 60 + 0.0025, atol=0.004)


def test_a_short_spike_survives_only_with_the_native_rate_or_the_filter():
    t = np.arange(0, 1, 0.005)
    ft = np.zeros((len(t), 6))
    ft[(t > 0.500) & (t < 0.515), 2] = 10.0  # a 15 ms contact spike
    t_img = np.arange(0.02, 1, 1 / 30)
    arrays = EpisodeArrays(t_img, {}, t, ft, np.zeros((len(t_img) - 1, 10)))
    anchors = t_img[(t_img > 0.45) & (t_img < 0.6)]
    seen = {}
    for rate, antialias in ((200, True), (30, False), (30, True)):
        window, _ = select_ft(arrays, anchors, WindowSpec(ft_rate_hz=rate, antialias=antialias))
        seen[rate, antialias] = window[..., 2].max()
    assert seen[200, True] == 10.0
    assert seen[30, False] < 1.0  # plain decimation at 30 Hz steps over it
    assert 2.0 < seen[30, True] < 10.0  # the boxcar keeps its energy, smeared


def test_action_chunks_pad_with_hold_actions():
    actions = np.arange(50, dtype=float).reshape(5, 10)
    chunk, pad = action_chunk(actions, np.array([0, 3]), WindowSpec(horizon=4), last_width=0.02)
    assert np.array_equal(chunk[0], actions[:4])
    assert not pad[0].any()
    assert np.array_equal(chunk[1, :2], actions[3:5])
    assert pad[1].tolist() == [False, False, True, True]
    assert np.allclose(chunk[1, 2], [0, 0, 0, 1, 0, 0, 0, 1, 0, 0.02])


def test_ft_across_a_gap_or_past_the_end_is_padded_not_passed_off_as_measured():
    arrays = _episode(3)
    t, ft = arrays.ft_time_s, arrays.ft
    keep = (t < 0.5) | (t > 0.6)  # a 100 ms gap in the stream
    gappy = EpisodeArrays(arrays.image_time_s, {}, t[keep], ft[keep], arrays.action, "gappy")
    spec = WindowSpec()  # 200 Hz, 8 samples over 35 ms
    inside, after, before = 0.58, 0.6225, 0.45
    window, padded = select_ft(gappy, np.array([before, inside, after]), spec)
    assert not padded[0].any()
    assert padded[1].all()  # every slot inside the gap is stale
    assert padded[2].tolist() == [True] * 4 + [False] * 4  # the window reaching back into it
    ends_early = EpisodeArrays(arrays.image_time_s, {}, t[t < 0.5], ft[t < 0.5], arrays.action, "short")
    assert select_ft(ends_early, np.array([0.8]), spec)[1].all()
    with pytest.raises(ValueError, match="gappy: anchor time 1 is nan"):
        select_ft(gappy, np.array([0.3, np.nan]), spec)


def test_bad_episodes_give_clear_errors():
    arrays = _episode(2)
    t = arrays.ft_time_s.copy()
    t[9] = t[8]
    with pytest.raises(ValueError, match="ft_time_s not increasing at index 9"):
        EpisodeArrays(arrays.image_time_s, {}, t, arrays.ft, arrays.action)
    ft = arrays.ft.copy()
    ft[4, 1] = np.nan
    with pytest.raises(ValueError, match="F/T sample 4 is not finite"):
        EpisodeArrays(arrays.image_time_s, {}, arrays.ft_time_s, ft, arrays.action)
    with pytest.raises(ValueError, match="empty F/T window"):
        select_ft(arrays, np.array([arrays.ft_time_s[0] - 0.01]), WindowSpec())
    with pytest.raises(ValueError, match="actions for"):
        EpisodeArrays(arrays.image_time_s, {}, arrays.ft_time_s, arrays.ft, arrays.action[:-2])
    one_frame = EpisodeArrays(arrays.image_time_s[:1], {}, arrays.ft_time_s, arrays.ft, arrays.action[:0], "tiny")
    with pytest.warns(UserWarning, match="skipped 1 of 2 episodes"):
        index = window_index([arrays, one_frame], WindowSpec())
    assert set(index[:, 0]) == {0}


def test_normalizer_round_trip_and_split(tmp_path):
    episodes = [_episode(s) for s in range(5)]
    train, val = split_episodes(5, 0.2, seed=0)
    assert len(val) == 1
    assert sorted(train + val) == list(range(5))
    norm = Normalizer.fit([episodes[i] for i in train])
    a = episodes[0].action
    assert np.allclose(norm.unnormalize_action(norm.normalize_action(a)), a)
    scaled = norm.normalize_action(np.concatenate([episodes[i].action for i in train]))
    assert scaled[:, [0, 1, 2, 9]].min() >= -1 - 1e-9
    assert scaled[:, [0, 1, 2, 9]].max() <= 1 + 1e-9
    norm.save(tmp_path / "norm.json")
    loaded = Normalizer.load(tmp_path / "norm.json")
    assert np.array_equal(loaded.ft_std, norm.ft_std)
    assert np.array_equal(loaded.action_scale, norm.action_scale)


def test_a_quantile_range_is_not_set_by_a_few_large_steps(tmp_path):
    """A press of 0.05 mm a frame with one 5 mm step an episode (the press eased in one frame):
    the min-max range makes the press 2 % of it; the 1 % quantiles make it most of it, clipping
    the large steps to the range's edge."""
    episodes = [_episode(s, duration=5.0) for s in range(4)]  # 4 large steps in about 600
    for e in episodes:
        e.action[:, 1] = 5e-5 + np.random.default_rng(0).normal(0, 1e-5, len(e.action))
        e.action[len(e.action) // 2, 1] = 5e-3
    extremes, robust = Normalizer.fit(episodes), Normalizer.fit(episodes, action_quantile=0.01)
    assert extremes.action_quantile == 0
    assert extremes.action_scale[1] > 2e-3
    press = episodes[0].action[:5]
    assert np.abs(extremes.normalize_action(press)[:, 1] - extremes.normalize_action(press)[:, 1].mean()).max() < 0.02
    assert np.ptp(robust.normalize_action(press)[:, 1]) > 0.2  # the press's variation now spans the range
    big = robust.normalize_action(episodes[0].action)
    assert big.min() >= -1
    assert big.max() <= 1
    assert big[len(big) // 2, 1] == 1.0  # clipped, not extrapolated
    robust.save(tmp_path / "robust.json")
    loaded = Normalizer.load(tmp_path / "robust.json")
    assert loaded.action_quantile == 0.01
    assert np.array_equal(loaded.normalize_action(press), robust.normalize_action(press))
    with pytest.raises(ValueError, match="action_quantile"):
        Normalizer.fit(episodes, action_quantile=0.5)


def test_a_compander_keeps_the_small_steps_resolved_and_the_large_ones_whole(tmp_path):
    episodes = [_episode(s, duration=5.0) for s in range(4)]
    for e in episodes:
        e.action[:, 1] = 5e-5 + np.random.default_rng(1).normal(0, 1e-5, len(e.action))
        e.action[len(e.action) // 2, 1] = 5e-3
    linear, companded = Normalizer.fit(episodes), Normalizer.fit(episodes, action_mu=20.0)
    press = np.concatenate([e.action for e in episodes])
    press = press[press[:, 1] < 1e-3]
    assert companded.normalize_action(press)[:, 1].std() > 5 * linear.normalize_action(press)[:, 1].std()
    everything = np.concatenate([e.action for e in episodes])
    z = companded.normalize_action(everything)
    assert z.min() >= -1 - 1e-9
    assert z.max() <= 1 + 1e-9  # no clipping needed: the extremes map to the ends
    np.testing.assert_allclose(companded.unnormalize_action(z), everything, rtol=0, atol=1e-12)  # nothing lost
    companded.save(tmp_path / "companded.json")
    loaded = Normalizer.load(tmp_path / "companded.json")
    assert loaded.action_mu == 20.0
    assert np.array_equal(loaded.normalize_action(everything), z)
    with pytest.raises(ValueError, match="action_mu"):
        Normalizer.fit(episodes, action_mu=-1.0)


def test_a_channel_the_demonstrations_never_move_stays_put():
    """Gears turned only about the tool axis: the tilt terms of rotation_6d are exactly 0 in every
    demonstration; whatever the network outputs there, the executed action keeps them at 0."""
    episodes = [_episode(s) for s in range(3)]
    for e in episodes:
        e.action[:, 5] = 0.0
    norm = Normalizer.fit(episodes)
    assert norm.action_scale[5] == 0
    assert np.all(norm.action_scale[[0, 1, 2, 9]] > 0)
    assert np.all(norm.normalize_action(episodes[0].action)[:, 5] == 0)
    network_output = np.random.default_rng(0).normal(size=(50, 10))
    assert np.all(norm.unnormalize_action(network_output)[:, 5] == 0)


def _to_training_episode(arrays: EpisodeArrays) -> Episode:
    n = len(arrays.image_time_s)
    pose = np.tile([0, 0, 0, 1.0, 0, 0, 0], (n, 1))
    return Episode({"tcp_pose": Stream(arrays.image_time_s, pose),
                    "action": Stream(arrays.image_time_s[:-1], arrays.action),
                    "ft": Stream(arrays.ft_time_s, arrays.ft),
                    "cam_wide": Stream(arrays.image_time_s, arrays.images["cam_wide"])}, {"seed": 0})


def test_windows_are_the_same_from_memory_and_from_a_store(tmp_path):
    episodes = [_episode(s) for s in range(4)]
    store = RecordingStore.create(tmp_path / "train.zarr", TRAINING_SCHEMA, name="training")
    for e in episodes:
        store.append(_to_training_episode(e))
    loaded = [EpisodeArrays.from_store(RecordingStore.open(tmp_path / "train.zarr"), i) for i in range(4)]
    spec = WindowSpec(ft_rate_hz=60)
    norm = Normalizer.fit(episodes)
    direct = WindowDataset(episodes, spec, norm, image_px=4, train=False)
    stored = WindowDataset(loaded, spec, norm, image_px=4, train=False)
    alone = WindowDataset([episodes[2]], spec, norm, image_px=4, train=False)
    assert len(direct) == len(stored)
    for i in range(0, len(direct), 7):
        a, b = direct[i], stored[i]
        assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a)
    offset = int(np.sum(direct.index[:, 0] < 2))
    for i in range(len(alone)):
        a, b = alone[i], direct[offset + i]
        assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a)


def test_dataset_items_and_augmentation():
    import torch

    episodes = [_episode(s, n_img_px=12) for s in range(2)]
    norm = Normalizer.fit(episodes)
    spec = WindowSpec()
    train = WindowDataset(episodes, spec, norm, image_px=16, train=True)
    evaluation = WindowDataset(episodes, spec, norm, image_px=16, train=False)
    item = evaluation[3]
    assert item["cam_wide"].shape == (2, 3, 16, 16)
    assert item["cam_wide"].dtype == torch.float32
    assert item["ft"].shape == (8, 6)
    assert item["action"].shape == (8, 10)
    assert 0.0 <= item["cam_wide"].min()
    assert item["cam_wide"].max() <= 1.0
    assert torch.equal(evaluation[3]["cam_wide"], evaluation[3]["cam_wide"])  # no augmentation at evaluation
    shifted = [not torch.equal(train[3]["cam_wide"], item["cam_wide"]) for _ in range(10)]
    assert any(shifted)
    batch = next(iter(torch.utils.data.DataLoader(evaluation, batch_size=4)))
    assert batch["cam_wide"].shape == (4, 2, 3, 16, 16)
    assert batch["action_is_pad"].shape == (4, 8)


def test_the_tracked_pose_rides_along_the_image_frames():
    """rgb_proprio's input: each window carries the tracked pose of its observed frames, normalized
    by statistics of the training episodes; a wrong-sized or non-finite pose is refused by name."""
    import dataclasses

    rng = np.random.default_rng(0)
    episodes = [_episode(s) for s in range(2)]
    episodes = [dataclasses.replace(e, pose=rng.normal(0.3, 0.05, (len(e.image_time_s), 9))) for e in episodes]
    norm = Normalizer.fit(episodes)
    allpose = np.concatenate([e.pose for e in episodes])
    assert np.allclose(norm.pose_mean, allpose.mean(axis=0))
    assert np.allclose(norm.pose_std, allpose.std(axis=0))
    data = WindowDataset(episodes, WindowSpec(), norm, image_px=4, train=False)
    window, item = data.window(5), data[5]
    assert np.array_equal(window["pose"], episodes[data.index[5][0]].pose[window["frames"]])
    assert np.allclose(item["pose"].numpy(), (window["pose"] - norm.pose_mean) / norm.pose_std, atol=1e-6)
    obs = data.observation(5)  # what predict_action takes: physical units, normalized by the policy
    assert obs["ft"].shape == (1, *item["ft"].shape)
    assert obs["pose"].shape == (1, *item["pose"].shape)
    assert np.allclose(norm.normalize_ft(obs["ft"][0].numpy()), item["ft"].numpy(), atol=1e-5)
    assert np.allclose(norm.normalize_pose(obs["pose"][0].numpy()), item["pose"].numpy(), atol=1e-5)
    assert not np.allclose(obs["ft"][0].numpy(), item["ft"].numpy())
    assert set(obs) == {"cam_wide", "ft", "pose"}
    assert np.array_equal(obs["cam_wide"][0].numpy(), item["cam_wide"].numpy())
    bad = episodes[0].pose.copy()
    bad[4, 2] = np.nan
    with pytest.raises(ValueError, match="synthetic 0: pose 4 is not finite"):
        dataclasses.replace(episodes[0], pose=bad)
    with pytest.raises(ValueError, match=r"pose has shape \(3, 9\)"):
        dataclasses.replace(episodes[0], pose=bad[:3])
    # Without poses nothing changes: no 'pose' in the items, identity statistics.
    plain = Normalizer.fit([_episode(0)])
    assert np.array_equal(plain.pose_mean, np.zeros(9))
    assert "pose" not in WindowDataset([_episode(0)], WindowSpec(), plain, image_px=4)[0]


def test_event_answers_measure_the_reply_against_the_window():
    from manipforce_lite.windowing import event_answers

    def meta(seed, event_s, phases, success=True, kind="demonstration"):
        return {"seed": seed, "kind": kind, "success": success, "events": {"event_s": event_s}, "phases": phases}

    metas = [meta(1, 2.0, [("push", 0.0), ("ease", 2.2), ("release", 2.25)]),  # 200-250 ms later: outside
             meta(2, 2.0, [("push", 0.0), ("ease", 2.02)]),                      # 20 ms: inside 33 ms
             meta(3, None, [("push", 0.0)]), meta(4, 1.0, [("push", 0.0)]),     # no event / no answer
             meta(5, 1.0, [("ease", 1.1)], success=False), meta(6, 1.0, [("ease", 1.1)], kind="calibration")]
    rows = event_answers(metas)
    assert [r["seed"] for r in rows] == [1, 2]
    assert [r["in_window"] for r in rows] == [False, True]
    assert np.isclose(rows[0]["delay_s"], 0.2)
    assert rows[0]["answer_s"] == 2.2
    assert rows[0]["done_s"] == 2.25
    assert np.isclose(rows[0]["done_delay_s"], 0.25)
    assert rows[1]["done_s"] == rows[1]["answer_s"] == 2.02
    # A window reaching 0.3 s back still holds the event when the answer ends, 250 ms late; one
    # of 0.22 s holds it at the answer's first step and not at its last.
    assert [r["in_window"] for r in event_answers(metas, WindowSpec(ft_window_s=0.3))] == [True, True]
    assert [r["in_window"] for r in event_answers(metas, WindowSpec(ft_window_s=0.22))] == [False, True]


def test_event_spans_reach_from_before_the_event_to_the_answers_end():
    from manipforce_lite.windowing import event_spans

    metas = [{"events": {"event_s": 2.0}, "phases": [("push", 0.0), ("ease", 2.2), ("release", 2.5)]},
             {"events": {"event_s": None}, "phases": [("push", 0.0)]}, {"phases": [("push", 0.0)]},
             {"events": {"event_s": 3.0}, "phases": [("push", 0.0)]}]  # no answer after the event
    assert event_spans(metas, 0.5) == [(1.5, 2.5), None, None, None]
    with pytest.raises(ValueError, match="lead_s"):
        event_spans(metas, -0.1)


def test_oversampled_windows_draw_the_event_span_more_often():
    import torch

    from manipforce_lite.windowing import OversampledWindows

    episodes = [_episode(s, n_img_px=8) for s in range(2)]
    data = WindowDataset(episodes, WindowSpec(), Normalizer.fit(episodes), image_px=8, train=False)
    spans = [(0.2, 0.5), None]
    weighted = OversampledWindows(data, spans, repeats=3)
    t_anchor = np.array([episodes[e].image_time_s[a] for e, a in data.index])
    in_span = (data.index[:, 0] == 0) & (t_anchor >= 0.2) & (t_anchor <= 0.5)
    assert 5 < in_span.sum() < 12  # about 0.3 s of 30 Hz frames
    assert np.array_equal(weighted.in_span, in_span)
    assert len(weighted) == len(data) + 3 * in_span.sum()
    counts = np.bincount(weighted.rows, minlength=len(data))
    assert set(counts[in_span]) == {4}
    assert set(counts[~in_span]) == {1}
    # A draw is the window it stands for, unchanged.
    draws = [len(data), len(data) + 1]
    batch, plain = weighted.batch(draws), data.batch(weighted.rows[draws])
    assert all(torch.equal(batch[k], plain[k]) for k in plain)
    assert torch.equal(weighted[len(data)]["action"], data[int(weighted.rows[len(data)])]["action"])
    assert len(OversampledWindows(data, spans, repeats=0)) == len(data)
    with pytest.raises(ValueError, match="no window of"):
        OversampledWindows(data, [None, None], repeats=2)
    with pytest.raises(ValueError, match="1 spans for 2 episodes"):
        OversampledWindows(data, spans[:1], repeats=2)


def _anchored_episode(seed: int, n: int = 40):
    """A synthetic episode with a tracked TCP that wanders and a commanded TCP leading it by a press."""
    from scipy.spatial.transform import Rotation

    from manipforce_lite.geometry import make_transform, pose9_from_transform

    rng = np.random.default_rng(seed)
    t_img = np.arange(n) / 30.0
    t_ft = np.arange(int(n / 30.0 * 200)) / 200.0
    R = Rotation.from_rotvec(np.cumsum(rng.normal(size=(n, 3)) * 0.01, axis=0)).as_matrix()
    p = np.cumsum(rng.normal(size=(n, 3)) * 0.0001, axis=0)
    lead = make_transform(Rotation.from_rotvec(rng.normal(size=(n, 3)) * 0.005).as_matrix(),
                          np.array([0, 0, -0.002]) + rng.normal(size=(n, 3)) * 1e-4)
    tcp = make_transform(R, p)
    action = rng.normal(size=(n - 1, 10))
    arrays = EpisodeArrays(t_img, {}, t_ft, np.zeros((len(t_ft), 6)), action, f"anchored {seed}",
                           pose9_from_transform(tcp), pose9_from_transform(tcp @ lead))
    return arrays, tcp, tcp @ lead


def test_anchored_actions_state_each_target_in_the_tcp_frame_of_the_chunks_first_frame():
    from manipforce_lite.geometry import decode_pose_delta, make_transform
    from manipforce_lite.windowing import anchored_chunk, window_actions

    arrays, tcp, target = _anchored_episode(0)
    spec = WindowSpec(horizon=8, action_frame="anchored")
    anchors = np.array([0, 5, 30, 36])
    chunk, pad = anchored_chunk(arrays, anchors, spec)
    assert chunk.shape == (4, 8, 10) and pad.shape == (4, 8)
    for a, anchor in enumerate(anchors):
        for k in range(8):
            frame = min(anchor + k + 1, len(tcp) - 1)  # past the end the last target holds
            p, R = decode_pose_delta(chunk[a, k, :9])
            assert np.allclose(tcp[anchor] @ make_transform(R, p), target[frame], atol=1e-9)
            assert chunk[a, k, 9] == arrays.action[min(anchor + k, len(arrays.action) - 1), 9]
            assert pad[a, k] == (anchor + k >= len(arrays.action))
    # The press: the first row of a chunk is the lead of the next frame's target, 2 mm below the tool.
    assert np.allclose(chunk[:, 0, 2], -0.002, atol=1e-3)
    assert np.array_equal(window_actions(arrays, anchors, spec)[0], chunk)
    assert np.array_equal(window_actions(arrays, anchors, WindowSpec(horizon=8))[0],
                          action_chunk(arrays.action, anchors, WindowSpec(horizon=8), arrays.action[-1, 9])[0])
    # A normalizer for anchored windows spans their rows, not the per-frame steps.
    norm = Normalizer.fit([arrays], spec=spec)
    rows = anchored_chunk(arrays, np.arange(len(arrays.action)), spec)
    assert np.allclose(norm.action_offset + norm.action_scale, rows[0][~rows[1]].max(axis=0))
    assert not np.allclose(Normalizer.fit([arrays]).action_scale, norm.action_scale)
    dataset = WindowDataset([arrays], spec, norm, image_px=4, train=False)
    item = dataset.window(3)
    assert np.allclose(item["action"], anchored_chunk(arrays, np.array([dataset.index[3, 1]]), spec)[0][0])
    with pytest.raises(ValueError, match="action_frame must be one of"):
        WindowSpec(action_frame="absolute")
    bare = EpisodeArrays(arrays.image_time_s, {}, arrays.ft_time_s, arrays.ft, arrays.action, "bare", arrays.pose)
    with pytest.raises(ValueError, match="bare: anchored actions need"):
        anchored_chunk(bare, anchors, spec)


def test_an_episode_reads_the_commanded_tcp_only_when_asked_and_names_a_store_without_it(tmp_path):
    arrays = _episode(1)
    store = RecordingStore.create(tmp_path / "train.zarr", TRAINING_SCHEMA, name="training")
    store.append(_to_training_episode(arrays))
    assert EpisodeArrays.from_store(store, 0).target is None
    with pytest.raises(ValueError, match="episode 0: no target_tcp_pose stream .* process its raw store again"):
        EpisodeArrays.from_store(store, 0, targets=True)
