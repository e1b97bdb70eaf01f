"""The handheld device's frames, mass properties and cameras, read from hardware/frames.yaml.

One typed object, :class:`DeviceHardware`, serves the simulator (which builds the device from
it), gravity compensation (the IMU-to-sensor rotation) and tracking (cube-to-TCP transform), so
none of them hard-codes a number of the rig.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from .config import hardware_dir
from .geometry import invert_transform, make_transform, matrix_from_rpy_deg

__all__ = ["FT_NATIVE_RATE_HZ", "CameraSpec", "GripperSpec", "ToolInertia", "FTSensorRange", "DeviceHardware",
           "load_hardware"]

SCHEMA_VERSION = 1
# The rig's F/T sensor (AIDIN AFT200) samples at 200 Hz: the native rate every window, recorder,
# demonstrator and simulated sensor starts from.
FT_NATIVE_RATE_HZ = 200.0


@dataclass(frozen=True)
class ToolInertia:
    """Mass (kg) and centre of mass (3,) in metres of a rigid part, in the ft frame."""

    mass_kg: float
    com_m: np.ndarray


@dataclass(frozen=True)
class GripperSpec:
    """Parallel-jaw gripper: opening range (m), and each jaw's mass (kg) and COM at zero opening
    (right jaw, ft frame; the left jaw is its mirror image in x)."""

    max_width_m: float
    jaw_mass_kg: float
    jaw_com_m: np.ndarray


@dataclass(frozen=True)
class FTSensorRange:
    """The F/T sensor's rated range per axis: |F_x|, |F_y|, |F_z| up to ``rated_force_n`` (N),
    |M_x|, |M_y|, |M_z| up to ``rated_torque_nm`` (Nm), of the load it carries (sensor frame)."""

    model: str
    rated_force_n: float
    rated_torque_nm: float

    def __post_init__(self) -> None:
        if not (self.rated_force_n > 0 and self.rated_torque_nm > 0):
            raise ValueError(f"the rated force and torque must be positive, got {self}")

    @staticmethod
    def axis_peaks(wrench: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(...,) the largest force axis (N) and the largest torque axis (Nm) of ``wrench`` (..., 6)."""
        magnitude = np.abs(np.asarray(wrench, dtype=np.float64))
        return magnitude[..., :3].max(axis=-1), magnitude[..., 3:].max(axis=-1)

    def load_fraction(self, wrench: np.ndarray) -> np.ndarray:
        """(...,) the largest axis of ``wrench`` (..., 6) as a fraction of its rated range (> 1:
        overloaded)."""
        force, torque = self.axis_peaks(wrench)
        return np.maximum(force / self.rated_force_n, torque / self.rated_torque_nm)


@dataclass(frozen=True)
class CameraSpec:
    """A wrist camera: its optical frame (OpenCV convention), fields of view and native size."""

    name: str
    frame: str
    model: str
    fovx_deg: float
    fovy_deg: float
    width_px: int
    height_px: int
    rate_hz: float


@dataclass(frozen=True)
class DeviceHardware:
    """Everything the kit knows about the rig. Transforms are (4, 4) in metres.

    Attributes:
        frame_parents: frame name -> parent frame name (None for the root, ``ft``).
        frame_poses: frame name -> T_parent_frame.
        tool: the part distal of the F/T sensor (what gravity compensation removes).
        ft_sensor: the F/T sensor's rated range.
        handle_mass_kg: the proximal part (handle, cameras, cube, brackets).
        gripper, cameras: see their classes.
        source: the file it was read from.
    """

    frame_parents: dict[str, str | None]
    frame_poses: dict[str, np.ndarray]
    tool: ToolInertia
    handle_mass_kg: float
    gripper: GripperSpec
    cameras: dict[str, CameraSpec]
    ft_sensor: FTSensorRange
    source: Path

    def transform(self, target: str, source: str) -> np.ndarray:
        """T_target_source: maps coordinates in frame ``source`` to frame ``target``."""
        return invert_transform(self._to_root(target)) @ self._to_root(source)

    def rotation(self, target: str, source: str) -> np.ndarray:
        """R_target_source (3, 3), e.g. ``rotation('ft', 'imu')`` is the paper's R^ft_imu."""
        return self.transform(target, source)[:3, :3]

    def _to_root(self, name: str) -> np.ndarray:
        if name not in self.frame_parents:
            raise KeyError(f"unknown frame {name!r} in {self.source}; known: {sorted(self.frame_parents)}")
        T = np.eye(4)
        while name is not None:
            T = self.frame_poses[name] @ T
            name = self.frame_parents[name]
        return T


def _vector(value, n: int, where: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (n,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{where} must be {n} finite numbers, got {value!r}")
    return array


def _frame_tree(frames: dict) -> tuple[dict[str, str | None], dict[str, np.ndarray]]:
    """Each frame's parent and (4, 4) pose in it from frames.yaml's ``frames``; ValueError unless
    they form one tree rooted at ``ft``."""
    parents: dict[str, str | None] = {}
    poses: dict[str, np.ndarray] = {}
    for name, entry in frames.items():
        parents[name] = entry.get("parent")
        if parents[name] is None:
            poses[name] = np.eye(4)
        else:
            pos = _vector(entry["pos"], 3, f"frames.{name}.pos")
            rpy = _vector(entry["rpy_deg"], 3, f"frames.{name}.rpy_deg")
            poses[name] = make_transform(matrix_from_rpy_deg(rpy), pos)
    roots = [n for n, p in parents.items() if p is None]
    if roots != ["ft"]:
        raise ValueError(f"frames must have exactly one root, 'ft'; roots found: {roots}")
    for name in parents:
        seen = {name}
        parent = parents[name]
        while parent is not None:
            if parent not in parents:
                raise ValueError(f"frames.{name}: unknown parent {parent!r}")
            if parent in seen:
                raise ValueError(f"frames.{name}: cycle through {parent!r}")
            seen.add(parent)
            parent = parents[parent]
    return parents, poses


def load_hardware(path: str | Path | None = None) -> DeviceHardware:
    """Read frames.yaml (default: hardware/frames.yaml of the kit) into a :class:`DeviceHardware`.

    Raises ValueError naming the file and key when a value is missing or malformed, or when the
    frames do not form one tree rooted at ``ft``.
    """
    path = Path(path) if path is not None else hardware_dir() / "frames.yaml"
    try:
        raw = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"device description not found: {path}") from None
    try:
        if raw.get("schema_version") != SCHEMA_VERSION:
            raise ValueError(f"schema_version must be {SCHEMA_VERSION}, got {raw.get('schema_version')!r}")
        parents, poses = _frame_tree(raw["frames"])
        tool = ToolInertia(float(raw["tool"]["mass_kg"]), _vector(raw["tool"]["com_m"], 3, "tool.com_m"))
        g = raw["gripper"]
        gripper = GripperSpec(float(g["max_width_m"]), float(g["jaw_mass_kg"]),
                              _vector(g["jaw_com_m"], 3, "gripper.jaw_com_m"))
        cameras = {}
        for name, c in raw["cameras"].items():
            if c["frame"] not in parents:
                raise ValueError(f"cameras.{name}.frame: unknown frame {c['frame']!r}")
            cameras[name] = CameraSpec(name=name, frame=c["frame"], model=str(c["model"]),
                                       fovx_deg=float(c["fovx_deg"]), fovy_deg=float(c["fovy_deg"]),
                                       width_px=int(c["width_px"]), height_px=int(c["height_px"]),
                                       rate_hz=float(c["rate_hz"]))
        handle_mass = float(raw["handle"]["mass_kg"])
        f = raw["ft_sensor"]
        ft_sensor = FTSensorRange(str(f["model"]), float(f["rated_force_n"]), float(f["rated_torque_nm"]))
    except KeyError as e:
        raise ValueError(f"{path}: missing key {e}") from None
    except (ValueError, TypeError) as e:
        raise ValueError(f"{path}: {e}") from None
    jaws_mass = 2 * gripper.jaw_mass_kg
    if not tool.mass_kg > jaws_mass:
        raise ValueError(f"{path}: tool.mass_kg ({tool.mass_kg}) must exceed the two jaws ({jaws_mass})")
    for needed in ("tcp", "cube", "imu"):
        if needed not in parents:
            raise ValueError(f"{path}: frames must define {needed!r}")
    return DeviceHardware(parents, poses, tool, handle_mass, gripper, cameras, ft_sensor, path)
