"""MuJoCo simulation of the ManipForce device (device.py), its sensors (sensors.py) and scripted
device motions (motions.py)."""
