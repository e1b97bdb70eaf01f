"""manipforce-lite: a notebook reproduction kit of ManipForce (force-guided policy learning with
a frequency-aware multimodal transformer), on a simulated handheld RGB + F/T rig.

Modules: config (profiles, paths), geometry (SE(3), rotation_6d, TCP-frame deltas), hardware
(the rig's frames and masses), markers (ArUco layout), gravity (tool identification and
compensation), sim (the MuJoCo device and its sensors), runner (notebooks as tests and runs).

On Linux without a display, offscreen rendering needs EGL (or OSMesa). MuJoCo reads
``MUJOCO_GL`` when it is first imported, so importing this package first selects EGL there
unless the variable is already set; import it before ``mujoco`` or set MUJOCO_GL yourself.
"""

import os as _os
import sys as _sys

if _sys.platform.startswith("linux") and not (_os.environ.get("DISPLAY") or _os.environ.get("WAYLAND_DISPLAY")):
    _os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
