"""The grid on a local Ray cluster (``ray.init(num_cpus=2)``): scheduling, failures, resource requests
(the smoke grid's summaries against a local run's: tests/test_grid.py)."""

import json
import sys

import pytest

from manipforce_lite.cluster import CellResources, run_on_ray
from manipforce_lite.files import write_bytes_atomic
from manipforce_lite.grid import Cell, Grid
from test_grid import TINY, registered

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.xdist_group("ray")  # one local cluster, on one worker


@pytest.fixture(scope="module")
def cluster():
    # The fake grids below are defined here, in a module the workers cannot import: send it by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=2, include_dashboard=False, object_store_memory=100 * 2**20, log_to_driver=False)
    yield
    ray.shutdown()


class _CountingGrid(Grid):
    """A grid whose cells only write their summary files; the rgb_only trials fail."""

    def _run_cell(self, cell):
        if cell.name == "gear_assembly/trials/rgb_only_seed0":
            raise RuntimeError("trial crashed")
        for name in self.summary_files(cell):
            path = self.root / name
            path.parent.mkdir(parents=True, exist_ok=True)
            text = json.dumps({"cell": cell.name}) if name.endswith(".json") else \
                "seed,success,lenient_success,damage,mean_force_n,peak_force_n,time_to_success_s\n" + "".join(
                    f"{seed},False,False,,0.0,0.0,\n" for seed in self.spec.report_seeds())
            write_bytes_atomic(path, text.encode())  # as the real cells do: the driver reads tables meanwhile
        return "ok"


def test_a_failed_cell_stops_new_ones_and_keeps_what_finished(cluster, tmp_path):
    grid = registered(_CountingGrid(TINY, tmp_path / "runs", results_dir=tmp_path / "results"))
    lines = []
    with pytest.raises(RuntimeError, match="trial crashed"):
        run_on_ray(grid, log=lines.append)
    failed = "gear_assembly/trials/rgb_only_seed0"
    at = next(k for k, line in enumerate(lines) if line.startswith(f"{failed}: failed"))
    assert not any("queued" in line for line in lines[at:])  # no cell starts after the failure
    done = {cell.name for cell, is_done in grid.status() if is_done}
    assert failed not in done
    assert "gear_assembly/train/fmt_seed0" in done  # what finished keeps its marker
    assert all(line.split(":")[0] in done for line in lines if ": done in" in line)
    left = {cell.name for cell in grid.pending()}  # a rerun runs what is left
    assert failed in left
    assert not done & left


def test_resource_requests():
    resources = CellResources()
    train = Cell("train", "gear_assembly", "fmt_seed0", "fmt")
    assert resources.request(train, on_gpu=False) == {"num_cpus": 2}
    assert resources.request(train, on_gpu=True) == {"num_cpus": 2, "num_gpus": 1.0}
    assert resources.request(Cell("trials", "gear_assembly", "fmt_seed0"), on_gpu=True) == {"num_cpus": 1, "num_gpus": 0.25}
    # The expert and the blind script, the demonstrations and the search never use the GPU.
    for cell in (Cell("trials", "gear_assembly", "expert"), Cell("trials", "gear_assembly", "blind"),
                 Cell("demos", "gear_assembly"), Cell("blind", "gear_assembly")):
        assert "num_gpus" not in resources.request(cell, on_gpu=True), cell.name
    assert resources.request(Cell("blind", "gear_assembly"), on_gpu=False) == {"num_cpus": 2}
    with pytest.raises(ValueError, match="CellResources.train: a cell needs at least 1 CPU"):
        CellResources(train=0)
    with pytest.raises(ValueError, match="GPU shares"):
        CellResources(gpus_per_trials=0)
