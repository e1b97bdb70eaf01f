import mujoco
import numpy as np
import pytest

from manipforce_lite.geometry import make_transform, rotation_about_axis
from manipforce_lite.hardware import load_hardware
from manipforce_lite.markers import load_marker_layout, marker_corners
from manipforce_lite.sim.cameras import opencv_camera
from manipforce_lite.sim.device import Device, build_device_scene
from manipforce_lite.tracking import MarkerDetector
from manipforce_lite.viz import render_cameras


def test_tool_distal_of_the_sensor_matches_frames_yaml(device):
    hw = load_hardware()
    truth = device.tool_inertia()
    assert np.isclose(truth.mass_kg, hw.tool.mass_kg)
    assert np.allclose(truth.com_m, hw.tool.com_m, atol=1e-4)
    device.set_gripper_width(0.07)
    device.settle(0.5)
    assert np.isclose(device.gripper_width(), 0.07, atol=1e-3)
    # The jaws move symmetrically, so the COM does not depend on the opening.
    assert np.allclose(device.tool_inertia().com_m, hw.tool.com_m, atol=1e-4)


@pytest.mark.parametrize("axis, angle_deg", [((1, 0, 0), 0), ((1, 0, 0), 90), ((1, 0, 0), -90),
                                             ((0, 1, 0), 90), ((0, 1, 0), -90), ((1, 1, 0), 135)])
def test_static_wrench_follows_the_papers_model(device, axis, angle_deg):
    """A resting tool reads F = m g_ft and tau = r_com x m g_ft (g_ft pointing down)."""
    T = device.target_pose()
    T[:3, :3] = T[:3, :3] @ rotation_about_axis(np.array(axis, float), np.deg2rad(angle_deg))
    device.set_target(T)
    device.settle(1.5)
    tool = device.tool_inertia()
    g_ft = device.gravity_in_ft()
    w = device.wrench()
    assert np.allclose(w[:3], tool.mass_kg * g_ft, atol=2e-3)
    assert np.allclose(w[3:], np.cross(tool.com_m, tool.mass_kg * g_ft), atol=1e-4)
    # The IMU sees the same gravity: g_ft = R_ft_imu g_imu with g_imu = -specific force.
    R_ft_imu = load_hardware().rotation("ft", "imu")
    assert np.allclose(R_ft_imu @ -device.specific_force(), g_ft, atol=1e-3)
    assert np.allclose(device.angular_velocity(), 0.0, atol=1e-3)


def test_compliance_controller_follows_its_target(device):
    T = device.target_pose()
    T[:3, 3] += [0.05, -0.02, 0.03]
    device.set_target(T)
    device.settle(1.0)
    assert np.allclose(device.ft_pose()[:3, 3], T[:3, 3], atol=1.5e-3)  # sags about 1 mm under its weight
    assert np.allclose(device.ft_pose()[:3, :3], T[:3, :3], atol=5e-3)


def test_tcp_and_cube_sit_where_frames_yaml_says(device):
    hw = load_hardware()
    T_ft = device.ft_pose()
    assert np.allclose(device.tcp_pose(), T_ft @ hw.transform("ft", "tcp"), atol=1e-9)
    # The paper's rig: TCP at about (0, -0.134, 0.135) m from the cube centre, in the cube frame.
    assert np.allclose(hw.transform("cube", "tcp")[:3, 3], [0, -0.134, 0.135], atol=1e-9)


def test_gripper_rejects_out_of_range_widths(device):
    with pytest.raises(ValueError, match="outside"):
        device.set_gripper_width(0.2)


def _face_camera_scene(distance_m: float = 0.25):
    """The device scene plus one camera facing each marker, at ``distance_m``, marker upright."""
    hw, layout = load_hardware(), load_marker_layout()
    spec = build_device_scene()
    model0 = spec.compile()
    dev0 = Device(model0, mujoco.MjData(model0))
    mujoco.mj_forward(model0, dev0.data)
    T_world_cube = dev0.ft_pose() @ hw.transform("ft", layout.cube_frame)
    views = {}
    for face in layout.faces:
        T = T_world_cube @ face.T_cube_face
        views[face.marker_id] = T
    for side, marker_id in layout.jaw_ids.items():
        geom = mujoco.mj_name2id(model0, mujoco.mjtObj.mjOBJ_GEOM, f"device/jaw_{side}_marker")
        views[marker_id] = make_transform(dev0.data.geom_xmat[geom].reshape(3, 3), dev0.data.geom_xpos[geom])
    for marker_id, T in views.items():
        # A MuJoCo camera's axes are (right, up, back): the face frame's (x, y, z).
        spec.worldbody.add_camera(name=f"face_{marker_id}", pos=list(T[:3, 3] + T[:3, 2] * distance_m),
                                  quat=list(_quat(T[:3, :3])), fovy=40.0)
    model = spec.compile()
    return model, mujoco.MjData(model), layout


def _quat(R):
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).reshape(9))
    return q


def test_marker_textures_are_real_arucos_at_the_modelled_corners():
    """Each marker, seen head-on, decodes to its id with its corners where markers.yaml and
    frames.yaml put them (to a quarter of a pixel, with the kit's edge-refined corners)."""
    model, data, layout = _face_camera_scene()
    device = Device(model, data)
    device.set_gripper_width(0.06)
    device.settle(0.5)
    width, height = 640, 480
    ids = sorted([f.marker_id for f in layout.faces] + list(layout.jaw_ids.values()))
    images = render_cameras(model, data, [f"face_{i}" for i in ids], width_px=width, height_px=height)
    detector = MarkerDetector(layout.dictionary)
    hw = load_hardware()
    T_world_cube = device.ft_pose() @ hw.transform("ft", layout.cube_frame)
    for marker_id, image in zip(ids, images):
        found = detector.detect(image)
        assert marker_id in found, f"marker {marker_id} not detected (found {sorted(found)})"
        detected = found[marker_id]
        # Where the model says the corners are, projected by the camera's pinhole model.
        if marker_id in layout.jaw_ids.values():
            side = next(s for s, i in layout.jaw_ids.items() if i == marker_id)
            geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"device/jaw_{side}_marker")
            T_face = make_transform(data.geom_xmat[geom].reshape(3, 3), data.geom_xpos[geom])
            T_face[:3, 3] += T_face[:3, 2] * model.geom_size[geom][2]
            size = layout.jaw_marker_m
        else:
            T_face = T_world_cube @ layout.face(marker_id).T_cube_face
            size = layout.cube_marker_m
        points = marker_corners(size) @ T_face[:3, :3].T + T_face[:3, 3]
        projected = opencv_camera(model, data, f"face_{marker_id}", width, height).project(points)
        assert np.abs(detected - projected).max() < 0.25, (marker_id, detected, projected)


def test_wrist_cameras_see_the_fingertips(device):
    images = render_cameras(device.model, device.data, ["device/wide", "device/close"], width_px=96, height_px=96)
    for image in images:
        assert image.shape == (96, 96, 3)
        assert image.dtype == np.uint8
        assert image.std() > 10  # not a blank frame
    # The fingers (dark) are in the middle column of both views.
    for image in images:
        assert image[20:80, 40:56].min() < 60


def test_device_attaches_to_any_scene_under_its_own_prefix():
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.001
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST  # the controller's damping, implicitly
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1, 1, 0.1])
    from manipforce_lite.sim.device import add_device
    down = np.diag([-1.0, 1.0, -1.0])
    add_device(spec, make_transform(down, np.array([0.3, 0.0, 0.5])), prefix="left/")
    add_device(spec, make_transform(np.eye(3), np.array([-0.3, 0.0, 0.5])), prefix="right/")
    model = spec.compile()
    data = mujoco.MjData(model)
    left, right = Device(model, data, "left/"), Device(model, data, "right/")
    for _ in range(500):
        left.carry_weight()
        right.carry_weight()
        mujoco.mj_step(model, data)
    assert np.allclose(left.ft_pose()[:3, 3], [0.3, 0, 0.5], atol=2e-3)
    assert np.allclose(right.ft_pose()[:3, 3], [-0.3, 0, 0.5], atol=2e-3)
    # Each sensor feels only its own tool: pointing down, gravity lies along +z of the ft frame.
    assert np.allclose(left.wrench()[:3], [0, 0, 0.7 * 9.81], atol=0.05)
    assert np.allclose(right.wrench()[:3], [0, 0, -0.7 * 9.81], atol=0.05)
    with pytest.raises(KeyError, match="no body named 'middle/handle'"):
        Device(model, data, "middle/")
