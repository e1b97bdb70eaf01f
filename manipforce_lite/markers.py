"""ArUco markers of the device: one description (hardware/markers.yaml) for printing, texturing
the simulated device and tracking; the ChArUco board and intrinsics calibration of the tracker.

Marker geometry follows OpenCV: a marker's corners are listed top-left, top-right,
bottom-right, bottom-left, at (-s/2, s/2), (s/2, s/2), (s/2, -s/2), (-s/2, -s/2) in its own
frame (x right, y up, z out of the marker toward the viewer), s being the marker's black edge.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from .config import hardware_dir
from .files import write_bytes_atomic
from .geometry import make_transform

__all__ = ["CubeFace", "CharucoSpec", "MarkerLayout", "load_marker_layout", "marker_image", "marker_corners",
           "CameraCalibration", "calibrate_intrinsics", "as_gray_image", "write_print_sheets"]

_AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0),
         "+z": (0, 0, 1), "-z": (0, 0, -1)}


@dataclass(frozen=True)
class CubeFace:
    """One marker face of the cube: its id and T_cube_face (origin at the face centre)."""

    marker_id: int
    T_cube_face: np.ndarray


@dataclass(frozen=True)
class CharucoSpec:
    """A ChArUco calibration board: squares_x x squares_y chessboard squares of ``square_m``,
    with ArUco markers of ``marker_m`` in the white squares."""

    dictionary_name: str
    squares_x: int
    squares_y: int
    square_m: float
    marker_m: float

    def board(self) -> cv2.aruco.CharucoBoard:
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary_name))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, dictionary)

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    def image(self, px_per_m: float) -> np.ndarray:
        """(H, W) uint8 picture of the board at ``px_per_m``, no margin; row 0 is the board's top."""
        w, h = (int(round(v * px_per_m)) for v in self.size_m)
        return self.board().generateImage((w, h), marginSize=0, borderBits=1)


@dataclass(frozen=True)
class MarkerLayout:
    """The device's markers.

    Attributes:
        dictionary_name: OpenCV predefined dictionary, e.g. ``"DICT_6X6_100"``.
        cube_frame: frame of hardware/frames.yaml the cube is defined in.
        cube_edge_m, cube_marker_m: cube edge and marker edge, metres.
        faces: the marker faces.
        jaw_ids: {"left": id, "right": id}; jaw_marker_m, jaw_plate_m: marker and plate edges.
        jaw_center_closed_m: (3,) the right jaw marker's centre with the jaws closed, ft frame.
        charuco: the tracker's calibration board.
    """

    dictionary_name: str
    cube_frame: str
    cube_edge_m: float
    cube_marker_m: float
    faces: tuple[CubeFace, ...]
    jaw_ids: dict[str, int]
    jaw_marker_m: float
    jaw_plate_m: float
    jaw_center_closed_m: np.ndarray
    charuco: CharucoSpec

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
        center = np.asarray(jaws["center_closed_m"], dtype=np.float64)
        if center.shape != (3,):
            raise ValueError(f"jaws.center_closed_m must be 3 numbers, got {jaws['center_closed_m']!r}")
        c = raw["charuco"]
        if not hasattr(cv2.aruco, c["dictionary"]):
            raise ValueError(f"charuco: unknown ArUco dictionary {c['dictionary']!r}")
        charuco = CharucoSpec(c["dictionary"], int(c["squares_x"]), int(c["squares_y"]),
                              float(c["square_m"]), float(c["marker_m"]))
        if not 0 < charuco.marker_m < charuco.square_m:
            raise ValueError("charuco.marker_m must be positive and smaller than charuco.square_m")
        layout = MarkerLayout(name, str(cube["frame"]), edge, marker, tuple(faces), jaw_ids,
                              float(jaws["marker_m"]), float(jaws["plate_m"]), center, charuco)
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

    Row 0 is the marker's top edge. Choose ``marker_px`` as a multiple of the marker's cell count
    (markerSize + 2) for cells of equal width; other sizes are drawn with cells 1 px apart.
    """
    cells = layout.dictionary.markerSize + 2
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


# --- images in ----------------------------------------------------------------------------

def as_gray_image(image: np.ndarray, name: str = "image") -> np.ndarray:
    """Validate an 8-bit image, (H, W) gray or (H, W, 3) RGB, and return it as (H, W) gray.

    Raises ValueError naming the problem (dtype, shape, size) so bad frames never reach OpenCV.
    """
    array = np.asarray(image)
    if array.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8, got {array.dtype}")
    if array.ndim == 3 and array.shape[2] == 3:
        array = cv2.cvtColor(np.ascontiguousarray(array), cv2.COLOR_RGB2GRAY)
    elif array.ndim != 2:
        raise ValueError(f"{name} must have shape (H, W) or (H, W, 3), got {array.shape}")
    if min(array.shape) < 16:
        raise ValueError(f"{name} is too small: {array.shape}")
    return np.ascontiguousarray(array)


# --- intrinsics calibration ---------------------------------------------------------------

@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics of a camera (OpenCV model).

    Attributes:
        K: (3, 3) camera matrix, pixels. dist: (5,) distortion (k1, k2, p1, p2, k3).
        image_size: (width_px, height_px).
        rms_px: overall reprojection RMS; per_view_rms_px: (V,) per used view.
        views_used: indices of the input images used; views_rejected: index -> reason.
    """

    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]
    rms_px: float = 0.0
    per_view_rms_px: np.ndarray = field(default_factory=lambda: np.zeros(0))
    views_used: tuple[int, ...] = ()
    views_rejected: dict = field(default_factory=dict)

    @classmethod
    def ideal(cls, K: np.ndarray, width_px: int, height_px: int) -> "CameraCalibration":
        """A distortion-free calibration with known K (e.g. a simulated camera's truth)."""
        return cls(np.asarray(K, dtype=np.float64), np.zeros(5), (int(width_px), int(height_px)))

    def to_dict(self) -> dict:
        return {"K": self.K.tolist(), "dist": self.dist.tolist(), "image_size": list(self.image_size),
                "rms_px": self.rms_px, "per_view_rms_px": self.per_view_rms_px.tolist(),
                "views_used": list(self.views_used),
                "views_rejected": {str(k): v for k, v in self.views_rejected.items()}}

    @classmethod
    def from_dict(cls, d: dict) -> "CameraCalibration":
        return cls(np.asarray(d["K"], dtype=np.float64), np.asarray(d["dist"], dtype=np.float64),
                   tuple(d["image_size"]), float(d["rms_px"]), np.asarray(d["per_view_rms_px"]),
                   tuple(d["views_used"]), {int(k): v for k, v in d["views_rejected"].items()})


def calibrate_intrinsics(images, board: cv2.aruco.CharucoBoard, *, min_corners: int = 8,
                         min_views: int = 5, fix_k3: bool = True) -> CameraCalibration:
    """Intrinsics from views of a ChArUco board (OpenCV 5: CharucoDetector, matchImagePoints,
    calibrateCamera).

    Args:
        images: sequence of 8-bit images of one camera, all the same size.
        board: the board (``layout.charuco.board()``).
        min_corners: a view with fewer detected chessboard corners is rejected.
        min_views: fewer usable views than this raises ValueError.
        fix_k3: hold the sixth-order radial term at 0 (OpenCV's advice for all but fisheye-like
            lenses: with a few views it fits noise and extrapolates badly at the image corners).

    Returns:
        :class:`CameraCalibration` with K, 5 distortion coefficients, the RMS reprojection error
        and the per-view errors; rejected views are listed with their reason.
    """
    detector = cv2.aruco.CharucoDetector(board)
    object_points, image_points, used, rejected = [], [], [], {}
    size = None
    for i, image in enumerate(images):
        gray = as_gray_image(image, f"images[{i}]")
        if size is None:
            size = gray.shape[::-1]
        elif gray.shape[::-1] != size:
            raise ValueError(f"images[{i}] is {gray.shape[::-1]}, the others {size}")
        corners, ids, _, _ = detector.detectBoard(gray)
        n = 0 if ids is None else len(ids)
        if n < min_corners:
            rejected[i] = f"{n} chessboard corners found (need {min_corners})"
            continue
        obj, img = board.matchImagePoints(corners, ids)
        object_points.append(obj.astype(np.float32))
        image_points.append(img.astype(np.float32))
        used.append(i)
    if size is None:
        raise ValueError("calibrate_intrinsics needs at least one image")
    if len(used) < min_views:
        raise ValueError(f"only {len(used)} usable views (need {min_views}); rejected: {rejected}")
    rms, K, dist, _, _, _, _, per_view = cv2.calibrateCameraExtended(
        object_points, image_points, size, None, None, flags=cv2.CALIB_FIX_K3 if fix_k3 else 0)
    return CameraCalibration(K, dist.reshape(-1)[:5], (int(size[0]), int(size[1])), float(rms),
                             per_view.reshape(-1), tuple(used), rejected)


# --- printable sheets ---------------------------------------------------------------------

_A4_MM = (210.0, 297.0)


def _label(canvas: np.ndarray, text: str, xy_px: tuple[int, int], px_per_mm: float) -> None:
    cv2.putText(canvas, text, xy_px, cv2.FONT_HERSHEY_SIMPLEX, 0.12 * px_per_mm, 0,
                max(1, int(px_per_mm * 0.25)), cv2.LINE_AA)


def _scale_bar(canvas: np.ndarray, origin_px: tuple[int, int], px_per_mm: float) -> None:
    """A 50 mm bar with its length written above it: measure it after printing."""
    x, y = origin_px
    length = int(round(50 * px_per_mm))
    canvas[y:y + int(round(2 * px_per_mm)), x:x + length] = 0
    _label(canvas, "50 mm (check after printing at 100 %)", (x, y - int(2 * px_per_mm)), px_per_mm)


def _sheet_cube_and_jaws(layout: MarkerLayout, px_per_mm: float) -> np.ndarray:
    w, h = (int(round(v * px_per_mm)) for v in _A4_MM)
    canvas = np.full((h, w), 255, np.uint8)
    margin = int(round(15 * px_per_mm))
    face_px = int(round(layout.cube_edge_m * 1000 * px_per_mm))
    marker_px = int(round(layout.cube_marker_m * 1000 * px_per_mm))
    gap = int(round(12 * px_per_mm))
    _label(canvas, f"ManipForce cube: {layout.dictionary_name}, {layout.cube_edge_m * 1000:.0f} mm faces, "
                   f"{layout.cube_marker_m * 1000:.0f} mm markers", (margin, margin), px_per_mm)
    items = [(f.marker_id, marker_px, face_px) for f in layout.faces]
    jaw_marker = int(round(layout.jaw_marker_m * 1000 * px_per_mm))
    jaw_plate = int(round(layout.jaw_plate_m * 1000 * px_per_mm))
    items += [(i, jaw_marker, jaw_plate) for i in layout.jaw_ids.values()]
    x, y = margin, margin + gap
    for marker_id, m_px, plate_px in items:
        if x + plate_px > w - margin:
            x, y = margin, y + face_px + gap
        canvas[y:y + plate_px, x:x + plate_px] = marker_image(layout, marker_id, m_px, plate_px)
        # A thin grey cut line around the plate.
        cv2.rectangle(canvas, (x - 1, y - 1), (x + plate_px, y + plate_px), 160, 1)
        _label(canvas, f"id {marker_id}", (x, y + plate_px + int(4 * px_per_mm)), px_per_mm)
        x += plate_px + gap
    _scale_bar(canvas, (margin, h - margin), px_per_mm)
    return canvas


def _sheet_charuco(spec: CharucoSpec, px_per_mm: float) -> np.ndarray:
    w, h = (int(round(v * px_per_mm)) for v in _A4_MM[::-1])  # landscape
    canvas = np.full((h, w), 255, np.uint8)
    board = spec.image(px_per_mm * 1000)
    y0, x0 = (h - board.shape[0]) // 2, (w - board.shape[1]) // 2
    canvas[y0:y0 + board.shape[0], x0:x0 + board.shape[1]] = board
    _label(canvas, f"ChArUco {spec.squares_x}x{spec.squares_y}, {spec.dictionary_name}, squares "
                   f"{spec.square_m * 1000:.0f} mm, markers {spec.marker_m * 1000:.0f} mm",
           (x0, max(int(5 * px_per_mm), y0 - int(2 * px_per_mm))), px_per_mm)
    return canvas


def write_print_sheets(out_dir: str | Path, layout: MarkerLayout | None = None, *, dpi: int = 300) -> list[Path]:
    """Write the cube/jaw marker sheet and the ChArUco board, as PNG (with DPI) and PDF, at true scale
    on A4. Print at 100 % (no "fit to page") and check the 50 mm bar."""
    from matplotlib.figure import Figure
    from PIL import Image

    layout = layout or load_marker_layout()
    px_per_mm = dpi / 25.4
    out_dir = Path(out_dir)
    written = []
    for name, canvas in (("device_markers", _sheet_cube_and_jaws(layout, px_per_mm)),
                         ("charuco_board", _sheet_charuco(layout.charuco, px_per_mm))):
        png = io.BytesIO()
        Image.fromarray(canvas).save(png, format="PNG", dpi=(dpi, dpi))
        written.append(write_bytes_atomic(out_dir / f"{name}.png", png.getvalue()))
        h, w = canvas.shape
        fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi)
        ax = fig.add_axes((0, 0, 1, 1))
        ax.imshow(canvas, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        ax.set_axis_off()
        pdf = io.BytesIO()
        fig.savefig(pdf, format="pdf", dpi=dpi)
        written.append(write_bytes_atomic(out_dir / f"{name}.pdf", pdf.getvalue()))
    return written
