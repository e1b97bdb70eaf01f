import dataclasses
from pathlib import Path

import numpy as np
import pytest

from manipforce_lite.geometry import matrix_from_rotation_6d
from manipforce_lite.sim.collect import Collector
from manipforce_lite.sim.tasks import TASKS, Task, get_task, register_task
from manipforce_lite.sim.tasks.common import (GiveDetector, LowPass, TaskBase, TaskConfig, heading, script_phase,
                                              stroke_script, turned, yaw_quaternion)


def _protocol_members() -> set[str]:
    """What the Task protocol declares: its attributes and its methods."""
    return set(Task.__annotations__) | {name for name, value in vars(Task).items()
                                        if callable(value) and not name.startswith("_")}


def test_every_registered_task_meets_the_interface():
    members = _protocol_members()
    assert {"build", "bind", "reset", "expert", "events", "object_pose", "tcp_in_tool", "ft_window_s"} <= members
    assert list(TASKS) == ["gear_assembly", "lan_plug_insertion", "open_lid", "battery_insertion", "box_flipping",
                           "battery_disassembly"]  # Table I's order
    for name, cls in TASKS.items():
        assert cls.name == name and issubclass(cls, TaskBase), name
        missing = [m for m in members if m != "tcp_in_tool" and not hasattr(cls, m)]
        assert not missing, (name, missing)
        assert set(cls.limits) and cls.max_duration_s > 0 and cls.release_width_m > 0, name
    # Bound to its scene, a task knows where the TCP sits in the tool frame, as the pressing hand reads it.
    with Collector(get_task("open_lid"), None) as collector:
        offset = collector.task.tcp_in_tool
        device = collector.device
        np.testing.assert_allclose(offset, (np.linalg.inv(device.ft_pose()) @ device.tcp_pose())[:3, 3])
        assert offset[2] > 0.05  # the TCP lies ahead of the sensor, along the tool axis
        collector.task.reset(0)
        T = collector.task.object_pose()
        assert T.shape == (4, 4)
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))


def test_every_tasks_config_draws_its_placement_the_shared_way():
    for name in TASKS:
        config = get_task(name).config
        assert isinstance(config, TaskConfig), name
        xy, yaw = config.draw_placement(np.random.default_rng(0))
        assert np.all(np.abs(xy - np.asarray(config.nominal_xy_m)) <= config.xy_range_m), name
        assert abs(np.degrees(yaw)) <= config.yaw_range_deg, name
    narrow = TaskConfig(xy_range_m=0.0, yaw_range_deg=0.0)
    xy, yaw = narrow.draw_placement(np.random.default_rng(1))
    assert np.array_equal(xy, np.asarray(narrow.nominal_xy_m))
    assert yaw == 0.0


def test_a_task_name_is_registered_once_and_looked_up_by_name():
    with pytest.raises(ValueError, match="unknown task 'juggling'"):
        get_task("juggling")
    with pytest.raises(ValueError, match="a task named 'open_lid' is registered already"):
        register_task(type("Impostor", (TaskBase,), {"name": "open_lid"}))
    assert TASKS["open_lid"].__name__ == "OpenLid"


def test_a_yaw_quaternion_turns_about_the_vertical():
    import mujoco

    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.array(yaw_quaternion(np.deg2rad(30))))
    np.testing.assert_allclose(R.reshape(3, 3), np.array([[np.cos(np.pi / 6), -0.5, 0], [0.5, np.cos(np.pi / 6), 0],
                                                          [0, 0, 1]]), atol=1e-12)


def test_low_pass_follows_a_sustained_load_not_a_spike():
    step = LowPass(0.02, 0.001)
    for _ in range(20):
        step.update(10.0)
    assert abs(step.value - 10 * (1 - (1 - 0.05) ** 20)) < 1e-9
    assert 6.0 < step.value < 6.6  # ~63 % after one tau
    spike = LowPass(0.02, 0.001)
    spike.update(100.0)  # 1 ms at 100 N
    for _ in range(50):
        spike.update(0.0)
    assert spike.peak == 5.0
    assert spike.value < 0.5


def test_script_phase_spreads_a_move_over_its_frames():
    a = script_phase(1.0, 30.0, 0.04, dz_m=0.012, yaw_rad=np.deg2rad(30))
    assert a.shape == (30, 10)
    assert np.isclose(a[:, 2].sum(), 0.012)
    assert np.all(a[:, 9] == 0.04)
    R = np.eye(3)
    for row in a:
        R = R @ matrix_from_rotation_6d(row[3:9])
    # Applied in the tool frame, whose z points down: about its -z is counterclockwise from above.
    assert np.isclose(np.arctan2(R[1, 0], R[0, 0]), -np.deg2rad(30))
    assert np.isclose(heading(turned(0.3) @ R), 0.3 + np.deg2rad(30))
    assert script_phase(0.0, 30.0, 0.04).shape == (0, 10)  # a still phase of no duration: no frames
    assert script_phase(0.0, 30.0, 0.04, dz_m=0.001).shape == (1, 10)  # a move: at least one
    assert np.all(script_phase(0.5, 30.0, 0.04, width_m=0.08)[:, 9] == 0.08)
    sideways = script_phase(0.4, 30.0, 0.001, dx_m=-0.003)
    assert np.isclose(sideways[:, 0].sum(), -0.003)
    assert np.all(sideways[:, 1:3] == 0)


@pytest.mark.parametrize("name", sorted(TASKS))
def test_every_task_keeps_the_interface(name):
    """What the rollout, the blind search and the notebooks read from any task."""
    with Collector(get_task(name), None) as c:
        task = c.task
        task.reset(3)
        events = task.events()
        assert {"damage", "event_s"} <= set(events)
        assert events["damage"] is None
        assert events["event_s"] is None
        assert all(peak in events and limit in events for peak, limit in task.limits.items())
        fields = {f.name for f in dataclasses.fields(task.blind_family)}
        assert set(task.blind_family.SPACE) == fields
        assert c.device.gripper_width() < task.release_width_m
        widths = task.blind_family().actions()[:, 9]
        if hasattr(task, "grasped"):
            # Holding the part the jaws are below the let-go threshold; the blind scripts open above it.
            assert task.grasped
            assert task.payload_kg() > 0
            assert widths[-1] > task.release_width_m
        else:  # non-prehensile, or a tool clamped for good: the jaws never open to let go
            assert np.all(widths < task.release_width_m)
            assert task.payload_kg() >= 0
        assert not task.success()
        assert not task.decided()
        signal = task.event_signal(np.zeros((4, 6)))
        assert signal.shape == (4,)
        assert np.all(signal == 0)
        assert task.event_signal_label.endswith("]")
        # A policy's F/T window holds the event through the demonstrator's whole answer to it.
        answer_s = getattr(type(task.expert(3)), "answer_latency_s", None)
        assert task.ft_window_s is None if answer_s is None else task.ft_window_s >= answer_s
        # The decisive event moves the part, however little.
        task.show_event(after=False)
        before = task.object_pose()
        task.show_event(after=True)
        assert 0 < np.abs(task.object_pose() - before).max() < 0.01


@pytest.mark.parametrize("name", sorted(TASKS))
def test_each_demonstrators_phases_are_its_tables(name):
    """Every phase a demonstration goes through has a handler in its expert's phase table, and
    the demonstration ends in one that ends it."""
    with Collector(get_task(name), None) as c:
        result = c.run(1)
        table = type(c.task.expert(1)).PHASES
    visited = [phase for phase, _ in result.phases]
    assert set(visited) <= set(table), f"phases without a handler: {set(visited) - set(table)}"
    assert visited[-1] in ("release", "lift", "hold"), f"ended in {visited[-1]}"
    assert "give_up" in table
    assert all(callable(handler) for handler in table.values())


def test_the_extending_guides_task_is_demonstrated_and_meets_the_interface():
    text = (Path(__file__).parents[1] / "docs" / "extending.md").read_text()
    section = text.split("## A task\n", 1)[1].split("\n## ", 1)[0]
    namespace: dict = {}
    try:
        for block in section.split("```python\n")[1:]:
            exec(block.split("\n```", 1)[0], namespace)
        assert "press_button" in TASKS
        test_every_task_keeps_the_interface("press_button")
        with Collector(get_task("press_button"), None) as c:
            results = [c.run(seed) for seed in range(3)]
            blind = c.task.blind_family().actions()
        assert [r.success for r in results] == [True] * 3, [(r.phases, r.events) for r in results]
        assert all([name for name, _ in r.phases] == ["press", "lift"] for r in results)
        assert all(r.events["peak_load_n"] < r.events["crush_n"] for r in results)
        assert blind.shape == (int(round(1.5 * 30)), 10)
    finally:
        TASKS.pop("press_button", None)


def test_a_give_is_a_fall_from_a_recent_high():
    give = GiveDetector(window_s=0.05, ratio=0.6)
    t = np.arange(0, 0.2, 0.005)
    load = np.where(t < 0.1, 20 * t, 0.5)  # rising to 2 N, then a sudden fall
    felt = [give(ti, li, 1.0) for ti, li in zip(t, load)]
    assert not any(felt[:20])
    assert felt[20]  # the first sample after the fall
    assert not any(felt[31:])  # 50 ms later the high has left the window
    slow = GiveDetector()
    assert not any(slow(ti, 2.0 - ti, 1.0) for ti in t)  # a slow decline is no give
    low = GiveDetector()
    assert not any(low(ti, li / 4, 1.0) for ti, li in zip(t, load))  # below the minimum


def test_a_stroke_script_goes_and_comes_back():
    into = stroke_script(0.010, 1.0, 0.5, 0.002, 30.0, 0.008, 0.02)
    away = stroke_script(-0.010, 1.0, 0.5, 0.002, 30.0, 0.008, 0.02)
    assert len(into) == 30 + 15 + 9 + 15
    assert np.isclose(into[:, 2].sum(), 0.008)
    assert np.isclose(away[:, 2].sum(), -0.008)
    assert np.all(into[:-15, 9] == 0.008)
    assert np.all(into[-15:, 9] == 0.02)


def test_the_demonstrator_presses_by_the_devices_own_stiffness():
    from manipforce_lite.sim.collect import Collector
    from manipforce_lite.sim.controller import ImpedanceSpec
    from manipforce_lite.sim.tasks import get_task

    with Collector(get_task("gear_assembly"), None, impedance=ImpedanceSpec(stiffness_n_per_m=500.0)) as soft:
        assert soft.device.stiffness_n_per_m == 500.0
        assert soft.device.stiffness_nm_per_rad == 40.0
        assert soft.task.expert(0).stiffness_n_per_m == 500.0
