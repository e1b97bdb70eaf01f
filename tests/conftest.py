import os

# Under pytest-xdist every worker (and every notebook kernel it starts) would otherwise run torch on
# all the cores, and workers x threads oversubscribe them: one thread each. Set before torch loads.
if int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) > 1:
    os.environ.setdefault("OMP_NUM_THREADS", "1")

import manipforce_lite  # noqa: E402, F401  (first: selects the offscreen GL back end before mujoco loads)
import mujoco
import numpy as np
import pytest
from hypothesis import strategies as st

from manipforce_lite.baselines import blind_policy, blind_trial
from manipforce_lite.geometry import matrix_from_quat_wxyz
from manipforce_lite.gravity import ToolParams
from manipforce_lite.sim.device import Device, build_device_scene


# Every MuJoCo warning (instability: "Nan, Inf or huge value in QACC", contact buffers full, ...)
# fails the test that caused it: the default handler only prints it and appends to MUJOCO_LOG.TXT.
_MUJOCO_WARNINGS: list[str] = []
mujoco.set_mju_user_warning(_MUJOCO_WARNINGS.append)


@pytest.fixture(autouse=True)
def no_mujoco_warnings(request):
    """A test marked ``mujoco_warns`` must make MuJoCo warn; any other must not."""
    before = len(_MUJOCO_WARNINGS)
    yield
    new = _MUJOCO_WARNINGS[before:]
    if request.node.get_closest_marker("mujoco_warns"):
        assert new, "the test expected MuJoCo to warn"
    else:
        assert not new, f"MuJoCo warned: {new}"


@pytest.fixture
def device() -> Device:
    """A freshly built device scene, settled at its default pose (gripper pointing down)."""
    model = build_device_scene().compile()
    dev = Device(model, mujoco.MjData(model))
    dev.settle(0.3)
    return dev


@pytest.fixture
def run_blind():
    """``run_blind(collector, seed, **parameters)``: one trial of the collector's task's blind
    script with those parameters (the tool's gravity parameters are unused: a blind script
    reads no F/T)."""
    tool = ToolParams(0.7, np.array([0.01, 0.01, 0.03]))
    return lambda collector, seed, **parameters: blind_trial(
        blind_policy(collector.task.blind_family(**parameters)), collector, seed, tool)


_quat = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 0.1)
rotations = _quat.map(lambda q: matrix_from_quat_wxyz(np.array(q)))
vectors = st.lists(st.floats(-2, 2, allow_nan=False), min_size=3, max_size=3).map(np.array)

# Property tests run on a shared 2-core CI machine: judge them by their assertions, not by time.
from hypothesis import settings as _settings  # noqa: E402

_settings.register_profile("kit", deadline=None)
_settings.load_profile("kit")


def pytest_collection_modifyitems(items):
    """The notebook tests first (stable: chapters 06-08 keep their order), so that under
    pytest-xdist the longest tests start at once and the short unit tests fill the gaps."""
    items.sort(key=lambda item: item.get_closest_marker("notebook") is None)
