"""The grid on a local Ray cluster (``ray.init(num_cpus=2)``): the same summaries as a local run."""

import json
import sys

import pytest
import torch

from manipforce_lite.cluster import CellResources, run_on_ray
from manipforce_lite.grid import Cell, Grid
from test_grid import TINY, registered

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.xdist_group("ray")  # one local cluster, on one worker

ONE_CPU_EACH = CellResources(demos=1, blind=1, encoder=1, train=1, trials=1)


@pytest.fixture(scope="module")
def cluster():
    # The fake grids below are defined here, in a module the workers cannot import: send it by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=2, include_dashboard=False, object_store_memory=100 * 2**20, log_to_driver=False)
    yield
    ray.shutdown()


def _summaries(results_dir):
    """Every summary file's content, a history without its run time (the one thing that differs)."""
    out = {}
    for path in sorted(results_dir.rglob("*")):
        if path.is_file() and "done" not in path.parts and path.name not in ("manifest.json", "protocol.json"):
            text = path.read_text()
            if path.name == "history.json":
                text = json.dumps({k: v for k, v in json.loads(text).items() if k != "seconds"})
            out[str(path.relative_to(results_dir))] = text
    return out


def test_the_smoke_grid_on_ray_writes_the_summaries_of_a_local_run(cluster, tmp_path):
    local = registered(Grid(TINY, tmp_path / "local", results_dir=tmp_path / "local_results"))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as each Ray cell of ONE_CPU_EACH runs
    try:
        local.run(log=lambda line: None)
    finally:
        torch.set_num_threads(threads)
    grid = registered(Grid(TINY, tmp_path / "ray", results_dir=tmp_path / "ray_results"))
    lines = []
    ran = run_on_ray(grid, log=lines.append, resources=ONE_CPU_EACH)
    assert sorted(c.name for c in ran) == sorted(c.name for c in grid.cells())
    for k, cell in enumerate(ran):  # each cell finished after what it needs
        assert set(cell.needs) <= {c.name for c in ran[:k]}, cell.name
    assert all(done for _, done in grid.status())  # verified: markers, manifest and files agree
    assert _summaries(grid.results_dir) == _summaries(local.results_dir)
    ray_tables, local_tables = grid.tables(), local.tables()
    for name, table in local_tables.items():
        assert ray_tables[name].equals(table), name
    marker = json.loads((grid.results_dir / "gear_assembly/done/train_fmt_seed0.json").read_text())
    assert marker["provenance"]["machine"] and marker["work"]["unit"] == "head_window"
    assert any(line.startswith("gear_assembly/trials/fmt_seed0: done in") for line in lines)
    assert run_on_ray(grid, log=lines.append) == []  # finished: nothing runs again


class _CountingGrid(Grid):
    """A grid whose cells only write their summary files; the rgb_only trials fail."""

    def _run_cell(self, cell):
        if cell.name == "gear_assembly/trials/rgb_only_seed0":
            raise RuntimeError("trial crashed")
        for name in self._summary_files(cell):
            path = self.root / name
            path.parent.mkdir(parents=True, exist_ok=True)
            text = json.dumps({"cell": cell.name}) if name.endswith(".json") else \
                "seed,success,lenient_success,damage,mean_force_n,peak_force_n,time_to_success_s\n" + "".join(
                    f"{seed},False,False,,0.0,0.0,\n" for seed in self.spec.report_seeds())
            path.write_text(text)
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
    assert failed not in done and "gear_assembly/train/fmt_seed0" in done  # what finished keeps its marker
    assert all(line.split(":")[0] in done for line in lines if ": done in" in line)
    left = {cell.name for cell in grid.pending()}  # a rerun runs what is left
    assert failed in left and not done & left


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
