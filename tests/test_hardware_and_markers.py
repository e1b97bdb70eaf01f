import cv2
import numpy as np
import pytest
import yaml

from manipforce_lite.config import hardware_dir
from manipforce_lite.hardware import load_hardware
from manipforce_lite.markers import load_marker_layout, marker_corners, marker_image


def test_frames_compose_and_invert():
    hw = load_hardware()
    T = hw.transform("tcp", "imu")
    assert np.allclose(T @ hw.transform("imu", "tcp"), np.eye(4))
    assert np.allclose(hw.transform("ft", "imu"), hw.transform("ft", "cam_wide") @ hw.transform("cam_wide", "imu"))
    R = hw.rotation("ft", "imu")
    assert np.allclose(R.T @ R, np.eye(3))
    assert np.isclose(np.linalg.det(R), 1.0)


def test_cameras_look_at_the_fingertips():
    hw = load_hardware()
    for cam in hw.cameras.values():
        T = hw.transform("ft", cam.frame)
        to_tcp = hw.transform("ft", "tcp")[:3, 3] - T[:3, 3]
        cos = to_tcp @ T[:3, 2] / np.linalg.norm(to_tcp)
        assert cos > np.cos(np.deg2rad(cam.fovy_deg / 2))  # the TCP is inside the vertical field of view


def _write(tmp_path, mutate):
    raw = yaml.safe_load(load_hardware().source.read_text())
    mutate(raw)
    path = tmp_path / "frames.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_bad_frames_yaml_names_file_and_key(tmp_path):
    path = _write(tmp_path, lambda raw: raw["tool"].pop("mass_kg"))
    with pytest.raises(ValueError, match=r"frames.yaml: missing key 'mass_kg'"):
        load_hardware(path)
    path = _write(tmp_path, lambda raw: raw["frames"]["tcp"].update(pos=[0, 0]))
    with pytest.raises(ValueError, match=r"frames.tcp.pos must be 3 finite numbers"):
        load_hardware(path)
    path = _write(tmp_path, lambda raw: raw["frames"]["imu"].update(parent="nowhere"))
    with pytest.raises(ValueError, match="unknown parent 'nowhere'"):
        load_hardware(path)
    with pytest.raises(KeyError, match="unknown frame 'elbow'"):
        load_hardware().transform("ft", "elbow")


def test_marker_layout_matches_the_paper():
    layout = load_marker_layout()
    assert layout.dictionary_name == "DICT_6X6_100"
    assert sorted(f.marker_id for f in layout.faces) == [0, 1, 2, 3, 4]
    assert layout.jaw_ids == {"left": 6, "right": 7}
    assert (layout.cube_edge_m, layout.cube_marker_m) == (0.058, 0.048)
    normals = np.array([f.T_cube_face[:3, 2] for f in layout.faces])
    assert len({tuple(n) for n in normals.round(6)}) == 5  # five different faces
    for face in layout.faces:
        R = face.T_cube_face[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3))
        assert np.isclose(np.linalg.det(R), 1.0)
        assert np.allclose(face.T_cube_face[:3, 3], R[:, 2] * 0.029)  # on the surface, facing out


@pytest.mark.parametrize("marker_id", [0, 4, 7])
def test_marker_image_decodes_to_its_id(marker_id):
    layout = load_marker_layout()
    image = marker_image(layout, marker_id, 240, 320)
    assert image.shape == (320, 320)
    assert image[0, 0] == 255
    corners, ids, _ = cv2.aruco.ArucoDetector(layout.dictionary).detectMarkers(image)
    assert list(np.asarray(ids).reshape(-1)) == [marker_id]
    # The black edge spans 240 px, centred.
    c = np.asarray(corners[0]).reshape(4, 2)
    assert np.allclose(c[0], [40, 40], atol=1.5)
    assert np.allclose(c[2], [279, 279], atol=1.5)


def test_marker_corners_are_in_opencv_order():
    c = marker_corners(0.048)
    assert np.allclose(c[0], [-0.024, 0.024, 0])
    assert np.allclose(c[2], [0.024, -0.024, 0])


def test_duplicate_marker_ids_are_rejected(tmp_path):
    raw = yaml.safe_load((hardware_dir() / "markers.yaml").read_text())
    raw["jaws"]["left"]["id"] = 0
    path = tmp_path / "markers.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ValueError, match="unique"):
        load_marker_layout(path)


def test_camera_fields_of_view_agree_with_their_aspect_ratio():
    # A pinhole camera's horizontal and vertical fields of view are tied by the image's aspect.
    for cam in load_hardware().cameras.values():
        aspect = cam.width_px / cam.height_px
        fovx = 2 * np.degrees(np.arctan(aspect * np.tan(np.deg2rad(cam.fovy_deg) / 2)))
        assert abs(fovx - cam.fovx_deg) < 3.0, cam.name


def test_print_sheets_are_at_true_scale(tmp_path):
    from PIL import Image

    from manipforce_lite.markers import write_print_sheets

    layout = load_marker_layout()
    paths = write_print_sheets(tmp_path, layout, dpi=200)
    assert sorted(p.name for p in paths) == ["charuco_board.pdf", "charuco_board.png", "device_markers.pdf",
                                            "device_markers.png"]
    px_per_mm = 200 / 25.4
    sheet = Image.open(tmp_path / "device_markers.png")
    assert np.allclose(sheet.info["dpi"], 200, atol=0.01)
    assert np.allclose(sheet.size, np.array([210, 297]) * px_per_mm, atol=1)  # A4 portrait
    corners, ids, _ = cv2.aruco.ArucoDetector(layout.dictionary).detectMarkers(np.asarray(sheet))
    sides = {int(i): np.linalg.norm(np.diff(np.asarray(c).reshape(4, 2), axis=0), axis=1).mean()
             for i, c in zip(ids.reshape(-1), corners)}
    assert sorted(sides) == [0, 1, 2, 3, 4, 6, 7]
    for marker_id, side_px in sides.items():
        expected_mm = 1000 * (layout.jaw_marker_m if marker_id in (6, 7) else layout.cube_marker_m)
        assert abs(side_px / px_per_mm - expected_mm) < 0.25, marker_id  # within a quarter millimetre
    board = np.asarray(Image.open(tmp_path / "charuco_board.png"))
    charuco, charuco_ids, _, _ = cv2.aruco.CharucoDetector(layout.charuco.board()).detectBoard(board)
    assert len(charuco_ids) == (layout.charuco.squares_x - 1) * (layout.charuco.squares_y - 1)
    square_px = np.linalg.norm(charuco[1, 0] - charuco[0, 0])
    assert abs(square_px / px_per_mm - 1000 * layout.charuco.square_m) < 0.25
    import re

    pdf = (tmp_path / "device_markers.pdf").read_bytes()
    box = [float(v) for v in re.search(rb"/MediaBox \[ ([\d. ]+) \]", pdf).group(1).split()]
    assert np.allclose(box, [0, 0, 595.28, 841.89], atol=1.0)  # A4 in points: the PDF prints at the same scale


def test_opencv_camera_matches_rendering():
    """A small sphere rendered by MuJoCo lands where the OpenCV model projects it."""
    import mujoco

    from manipforce_lite.sim.cameras import fovy_deg_from_intrinsics, opencv_camera
    from manipforce_lite.sim.scene import TrackerSpec, add_tracker_camera, new_scene
    from manipforce_lite.viz import render_cameras

    spec = new_scene(table=False)
    add_tracker_camera(spec, TrackerSpec())
    targets = [(0.05, 0.0, 0.2), (-0.15, 0.1, 0.05), (0.2, -0.1, 0.25)]
    glow = spec.add_material(name="glow", emission=1.0, specular=0.0, rgba=[1, 0, 0, 1])  # evenly lit
    for k, p in enumerate(targets):
        spec.worldbody.add_geom(name=f"dot{k}", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.004], pos=list(p),
                                material=glow.name)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    camera = opencv_camera(model, data, "tracker", 1280, 720)
    image = render_cameras(model, data, ["tracker"], width_px=1280, height_px=720)[0].astype(float)
    red = (image[:, :, 0] - image[:, :, 1:].mean(axis=2)) > 80
    for p in targets:
        u, v = camera.project(np.array([p]))[0]
        ys, xs = np.nonzero(red[int(v) - 12:int(v) + 13, int(u) - 12:int(u) + 13])
        assert abs(xs.mean() + int(u) - 12 - u) < 0.25
        assert abs(ys.mean() + int(v) - 12 - v) < 0.25
    assert np.isclose(fovy_deg_from_intrinsics(camera.K[1, 1], 720), TrackerSpec().fovy_deg)
