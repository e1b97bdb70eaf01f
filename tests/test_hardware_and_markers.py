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
    assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)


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
        assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
        assert np.allclose(face.T_cube_face[:3, 3], R[:, 2] * 0.029)  # on the surface, facing out


@pytest.mark.parametrize("marker_id", [0, 4, 7])
def test_marker_image_decodes_to_its_id(marker_id):
    layout = load_marker_layout()
    image = marker_image(layout, marker_id, 240, 320)
    assert image.shape == (320, 320) and image[0, 0] == 255
    corners, ids, _ = cv2.aruco.ArucoDetector(layout.dictionary).detectMarkers(image)
    assert list(np.asarray(ids).reshape(-1)) == [marker_id]
    # The black edge spans 240 px, centred.
    c = np.asarray(corners[0]).reshape(4, 2)
    assert np.allclose(c[0], [40, 40], atol=1.5) and np.allclose(c[2], [279, 279], atol=1.5)


def test_marker_corners_are_in_opencv_order():
    c = marker_corners(0.048)
    assert np.allclose(c[0], [-0.024, 0.024, 0]) and np.allclose(c[2], [0.024, -0.024, 0])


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
