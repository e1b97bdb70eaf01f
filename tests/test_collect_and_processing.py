import numpy as np
import pytest

from manipforce_lite.geometry import decode_pose_delta, integrate_pose_deltas, transform_from_pose7
from manipforce_lite.hardware import load_hardware
from manipforce_lite.processing import identify_tool_from_episode, process_episode, process_store
from manipforce_lite.recording import Episode, RecordingStore
from manipforce_lite.sim.collect import Collector, RecorderSpec, record_calibration
from manipforce_lite.sim.tasks import get_task

HW = load_hardware()


@pytest.fixture(scope="module")
def recorded():
    with Collector(get_task("gear_assembly"), RecorderSpec(wrist_px=32)) as collector:
        result = collector.run(seed=7)
    calibration = record_calibration(seed=0, n_poses=6, hold_s=0.8, move_s=1.0)
    return result, calibration


def test_expert_succeeds_and_streams_keep_their_own_clocks(recorded):
    result, _ = recorded
    assert result.success
    assert result.episode.meta["success"]
    phases = [p for p, _ in result.phases]
    assert phases == ["slide", "align", "insert", "pause", "release"]
    ep = result.episode
    rates = {name: 1 / np.median(np.diff(ep[name].time_s)) for name in ep.streams}
    assert rates["ft_raw"] == pytest.approx(200, rel=0.02)
    assert rates["imu"] == pytest.approx(200, rel=0.02)
    for name in ("cam_wide", "cam_close", "tracker"):
        assert rates[name] == pytest.approx(30, rel=0.05)
    assert ep["cam_wide"].data.shape[1:] == (32, 32, 3)
    # Independent clocks: the cameras are not sampled at the same instants as each other or the F/T.
    assert not np.isin(ep["cam_wide"].time_s, ep["cam_close"].time_s).all()
    assert ep.duration_s == pytest.approx(result.duration_s, abs=0.02)


def test_the_expert_pressed_with_contact_forces_visible_in_ft(recorded):
    result, calibration = recorded
    tool = identify_tool_from_episode(calibration, HW)
    train = process_episode(result.episode, tool, HW)
    ft = train["ft"]
    axial = -ft.data[:, 2]
    # Pressing on the key and seating: the hand regulates about 2.5-4 N (integral force control),
    # far above the sensor's 0.08 N noise, never a slam.
    assert 2.0 < axial.max() < 12.0
    # Sliding down the shaft, before the gear lands on the key (the expert then aligns): within +-1 N.
    landed_s = dict(result.phases)["align"] - 0.1
    assert np.abs(ft.data[ft.time_s < landed_s - 0.2, :3]).max() < 1.0


def test_calibration_episode_identifies_the_tool(recorded):
    _, calibration = recorded
    tool = identify_tool_from_episode(calibration, HW)
    assert abs(tool.mass_kg - HW.tool.mass_kg) / HW.tool.mass_kg < 0.02
    assert np.linalg.norm(tool.com_m - HW.tool.com_m) < 0.002


def test_actions_integrate_back_to_the_tracked_trajectory(recorded):
    result, calibration = recorded
    train = process_episode(result.episode, identify_tool_from_episode(calibration, HW), HW)
    T = transform_from_pose7(train["tcp_pose"].data)
    actions = train["action"].data
    assert actions.shape == (len(T) - 1, 10)
    dp, dR = decode_pose_delta(actions[:, :9])
    p, R = integrate_pose_deltas(T[0, :3, 3], T[0, :3, :3], dp, dR)
    assert np.abs(p - T[:, :3, 3]).max() < 1e-12
    assert np.abs(R - T[:, :3, :3]).max() < 1e-12
    assert np.allclose(actions[:, 9], train["gripper_width"].data[1:])
    # Tracked TCP against the truth (the "truth" tracker's noise, smoothed): sub-millimetre.
    T_true = transform_from_pose7(train["truth_tcp_pose"].data)
    assert np.median(np.linalg.norm(T[:, :3, 3] - T_true[:, :3, 3], axis=1)) < 0.001
    # Commanded-target actions exist and differ from the tracked ones where the hand presses; they
    # are the steps of the commanded TCP, which the store holds too (for anchored actions).
    assert train["target_action"].data.shape == actions.shape
    T_cmd = transform_from_pose7(train["target_tcp_pose"].data)
    dp, dR = decode_pose_delta(train["target_action"].data[:, :9])
    p, R = integrate_pose_deltas(T_cmd[0, :3, 3], T_cmd[0, :3, :3], dp, dR)
    assert np.abs(p - T_cmd[:, :3, 3]).max() < 1e-9 and np.abs(R - T_cmd[:, :3, :3]).max() < 1e-9


def test_close_camera_frames_never_come_from_the_future(recorded):
    result, calibration = recorded
    raw = result.episode
    train = process_episode(raw, identify_tool_from_episode(calibration, HW), HW)
    close_raw = raw["cam_close"]
    for t, image in zip(train["cam_close"].time_s, train["cam_close"].data):
        matches = np.flatnonzero((close_raw.data == image).all(axis=(1, 2, 3)))
        assert len(matches)
        assert close_raw.time_s[matches].min() <= t


def test_store_round_trip_and_processing_of_a_store(recorded, tmp_path):
    result, calibration = recorded
    raw = RecordingStore.create(tmp_path / "raw.zarr")
    raw.append(calibration)
    raw.append(result.episode)
    train = process_store(RecordingStore.open(tmp_path / "raw.zarr"), tmp_path / "train.zarr", HW)
    assert len(train) == 1
    assert train.schema_name == "training"
    assert train.validate() == []
    assert train.meta(0)["seed"] == 7
    assert train.meta(0)["frames"] == len(train.stream(0, "tcp_pose"))
    with pytest.raises(ValueError, match="no calibration episode"):
        empty = RecordingStore.create(tmp_path / "nocal.zarr")
        empty.append(result.episode)
        process_store(empty, tmp_path / "t2.zarr", HW)


def test_missing_stream_is_named(recorded):
    result, calibration = recorded
    raw = result.episode
    broken = type(raw)({k: v for k, v in raw.streams.items() if k != "tracker"}, raw.meta)
    with pytest.raises(ValueError, match="stream 'tracker' missing"):
        process_episode(broken, identify_tool_from_episode(calibration, HW), HW)


@pytest.mark.mujoco_warns
def test_an_unstable_simulation_is_an_error_not_a_silent_reset():
    import mujoco

    from manipforce_lite.sim.collect import check_stable

    model = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body><freejoint/><geom size=".1"/></body>'
                                           '</worldbody></mujoco>')
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data)
    check_stable(data, "a ball")  # fine
    data.qvel[0] = float("nan")
    mujoco.mj_step(model, data)  # MuJoCo resets the state and only warns
    with pytest.raises(RuntimeError, match="a ball: the simulation went unstable"):
        check_stable(data, "a ball")


def test_demonstrations_of_a_task_object_with_its_own_config(tmp_path):
    from manipforce_lite.sim.collect import collect_demonstrations
    from manipforce_lite.sim.tasks.gear_assembly import GearAssembly, GearAssemblyConfig, GearExpert

    task = GearAssembly(GearAssemblyConfig(strip_torque_range_nm=(0.2, 0.2)))
    store = collect_demonstrations(task, 1, tmp_path / "weak.zarr", recorder=RecorderSpec(wrist_px=32),
                                   calibration=False, progress=False)
    demo = store.meta(0)
    assert demo["task"] == "gear_assembly"
    assert demo["events"]["strip_torque_nm"] == pytest.approx(0.2)
    # The demonstrator's ranges are class attributes: a subclass presses with one force in every demonstration.
    class FirmExpert(GearExpert):
        press_range_n = (3.0, 3.0)

    assert [FirmExpert(task, seed).press_n for seed in (3, 4)] == [3.0, 3.0]
    assert GearExpert(task, 3).press_n != GearExpert(task, 4).press_n


def test_target_noise_perturbs_whole_segments_smoothly():
    from manipforce_lite.geometry import rotation_angle
    from manipforce_lite.sim.collect import TargetNoise

    assert not TargetNoise().active
    assert not TargetNoise(amplitude_m=0.002).active
    noise = TargetNoise(amplitude_m=0.002, amplitude_deg=1.0, fraction=0.5, segment_s=0.5)
    schedule = noise.schedule(20.0, np.random.default_rng(0))
    assert 0.3 < schedule.perturbed.mean() < 0.7
    k = int(np.flatnonzero(schedule.perturbed)[0])
    quiet = int(np.flatnonzero(~schedule.perturbed)[0])
    start, middle = k * 0.5, k * 0.5 + 0.25
    np.testing.assert_allclose(schedule.transform(start), np.eye(4), atol=1e-12)  # sin^2 rises from 0 ...
    np.testing.assert_allclose(schedule.transform(middle)[:3, 3], schedule.shift_m[k])  # ... to the full offset
    assert rotation_angle(schedule.transform(middle)[:3, :3]) == pytest.approx(np.linalg.norm(schedule.turn_rad[k]))
    np.testing.assert_array_equal(schedule.transform(quiet * 0.5 + 0.25), np.eye(4))
    many = TargetNoise(amplitude_m=0.002, fraction=1.0).schedule(2000.0, np.random.default_rng(1))
    assert np.sqrt(np.mean(np.sum(many.shift_m ** 2, axis=1))) == pytest.approx(0.002, rel=0.05)  # RMS size
    with pytest.raises(ValueError):
        TargetNoise(fraction=1.5)


def test_a_perturbed_demonstration_records_the_demonstrators_correction(recorded):
    """DART: the device follows the perturbed target, the demonstrator's own target is recorded
    beside it, and the commanded action runs from the executed target to the demonstrator's
    next one."""
    from manipforce_lite.sim.collect import TargetNoise

    plain, calibration = recorded
    tool = identify_tool_from_episode(calibration, HW)
    noise = TargetNoise(amplitude_m=0.002, amplitude_deg=1.0, fraction=0.5)
    with Collector(get_task("gear_assembly"), RecorderSpec(wrist_px=32)) as collector:
        noisy = collector.run(seed=7, noise=noise)
    assert "expert_target_pose" not in plain.episode.streams
    assert noisy.episode.meta["target_noise"]["fraction"] == 0.5
    executed, expert = noisy.episode["target_pose"].data, noisy.episode["expert_target_pose"].data
    gap_m = np.linalg.norm(executed[:, :3] - expert[:, :3], axis=1)
    assert 0.0005 < gap_m.max() < 0.01
    assert np.mean(gap_m < 1e-9) > 0.2  # perturbed for a part of the time only
    train = process_episode(noisy.episode, tool, HW)
    commanded = train["target_action"].data
    executed_only = {k: v for k, v in noisy.episode.streams.items() if k != "expert_target_pose"}
    naive = process_episode(Episode(executed_only, noisy.episode.meta), tool, HW)
    # The correction differs from the executed target's own motion where the noise acted, and
    # not elsewhere.
    differs = np.linalg.norm(commanded[:, :3] - naive["target_action"].data[:, :3], axis=1)
    assert differs.max() > 2e-4
    assert np.mean(differs < 1e-9) > 0.2
    # The commanded TCP the store keeps is the demonstrator's own target, not the executed one.
    own = np.linalg.norm(train["target_tcp_pose"].data[:, :3] - naive["target_tcp_pose"].data[:, :3], axis=1)
    assert own.max() > 2e-4 and np.mean(own < 1e-9) > 0.2
