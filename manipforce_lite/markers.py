"""ArUco markers of the device: one description (hardware/markers.yaml) for printing, texturing
the simulated device and tracking.

Marker geometry follows OpenCV: a marker's corners are listed top-left, top-right,
bottom-right, bottom-left, at (-s/2, s/2), (s/2, s/2), (s/2, -s/2), (-s/2, -s/2) in its own
frame (x right, y up, z out of the marker toward the viewer), s being the marker's black edge.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from .config import hardware_dir
from .geometry import make_transform

__all__ = ["CubeFace", "MarkerLayout", "load_marker_layout", "marker_image", "marker_corners"]

_AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0),
         "+z": (0, 0, 1), "-z": (0, 0, -1)}


@dataclass(frozen=True)
class CubeFace:
    """One marker face of the cube: its id and T_cube_face (origin at the face centre)."""

    marker_id: int
    T_cube_face: np.ndarray


@dataclass(frozen=True)
class MarkerLayout:
    """The device's markers.

    Attributes:
        dictionary_name: OpenCV predefined dictionary, e.g. ``"DICT_6X6_100"``.
        cube_frame: frame of hardware/frames.yaml the cube is defined in.
        cube_edge_m, cube_marker_m: cube edge and marker edge, metres.
        faces: the marker faces.
        jaw_ids: {"left": id, "right": id}; jaw_marker_m, jaw_plate_m: marker and plate edges.
    """

    dictionary_name: str
    cube_frame: str
    cube_edge_m: float
    cube_marker_m: float
    faces: tuple[CubeFace, ...]
    jaw_ids: dict[str, int]
    jaw_marker_m: float
    jaw_plate_m: float

    @property
    def dictionary(self) -> cv2.aruco.Dictionary:
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary_name))

    def face(self, marker_id: int) -> CubeFace:
        for face in self.faces:
            if face.marker_id == marker_id:
                return face
        raise KeyError(f"no cube face carries marker {marker_id}")


def _face_transform(normal: str, up: str, edge_m: float) -> np.ndarray:
    z = np.array(_AXES[normal], dtype=np.float64)
    y = np.array(_AXES[up], dtype=np.float64)
    if abs(z @ y) > 0:
        raise ValueError(f"face up axis {up} must be perpendicular to its normal {normal}")
    x = np.cross(y, z)
    return make_transform(np.stack([x, y, z], axis=1), z * edge_m / 2)


def load_marker_layout(path: str | Path | None = None) -> MarkerLayout:
    """Read hardware/markers.yaml (or ``path``); ValueError names the file and the bad entry."""
    path = Path(path) if path is not None else hardware_dir() / "markers.yaml"
    raw = yaml.safe_load(path.read_text())
    try:
        name = raw["dictionary"]
        if not hasattr(cv2.aruco, name):
            raise ValueError(f"unknown ArUco dictionary {name!r}")
        cube = raw["cube"]
        edge, marker = float(cube["edge_m"]), float(cube["marker_m"])
        if not 0 < marker < edge:
            raise ValueError(f"cube.marker_m ({marker}) must be positive and smaller than cube.edge_m ({edge})")
        faces = []
        for i, f in enumerate(cube["faces"]):
            if f["normal"] not in _AXES or f["up"] not in _AXES:
                raise ValueError(f"cube.faces[{i}]: normal and up must be one of {sorted(_AXES)}")
            faces.append(CubeFace(int(f["id"]), _face_transform(f["normal"], f["up"], edge)))
        jaws = raw["jaws"]
        jaw_ids = {"left": int(jaws["left"]["id"]), "right": int(jaws["right"]["id"])}
        layout = MarkerLayout(name, str(cube["frame"]), edge, marker, tuple(faces), jaw_ids,
                              float(jaws["marker_m"]), float(jaws["plate_m"]))
    except KeyError as e:
        raise ValueError(f"{path}: missing key {e}") from None
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    ids = [f.marker_id for f in layout.faces] + list(jaw_ids.values())
    if len(set(ids)) != len(ids):
        raise ValueError(f"{path}: marker ids must be unique, got {ids}")
    n_markers = layout.dictionary.bytesList.shape[0]
    if max(ids) >= n_markers or min(ids) < 0:
        raise ValueError(f"{path}: ids must lie in 0..{n_markers - 1} for {name}, got {ids}")
    return layout


def marker_image(layout: MarkerLayout, marker_id: int, marker_px: int, plate_px: int) -> np.ndarray:
    """(plate_px, plate_px) uint8 image: the marker, ``marker_px`` wide, centred on white.

    Row 0 is the marker's top edge. ``marker_px`` is rounded down to a multiple of the marker's
    cell count so every bit has the same number of pixels.
    """
    cells = layout.dictionary.markerSize + 2
    marker_px = (marker_px // cells) * cells
    if marker_px < cells or plate_px < marker_px:
        raise ValueError(f"need plate_px >= marker_px >= {cells}, got {plate_px} and {marker_px}")
    marker = cv2.aruco.generateImageMarker(layout.dictionary, marker_id, marker_px, borderBits=1)
    plate = np.full((plate_px, plate_px), 255, np.uint8)
    start = (plate_px - marker_px) // 2
    plate[start:start + marker_px, start:start + marker_px] = marker
    return plate


def marker_corners(marker_m: float) -> np.ndarray:
    """(4, 3) corners of a marker of edge ``marker_m`` in its own frame, in OpenCV order."""
    h = marker_m / 2
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
