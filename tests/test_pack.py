import json

import pytest
import torch

from manipforce_lite.cells import KINDS
from manipforce_lite.config import get_profile
from manipforce_lite.grid import Grid, GridSpec
from manipforce_lite.model import load_policy
from manipforce_lite.pack import PackError, demos_digest, install_pack, pack_dir, read_pack, write_pack
from manipforce_lite.provenance import cell_code
from test_grid import TINY


@pytest.fixture(scope="module")
def packed(tmp_path_factory):
    """TINY's gear cells trained in one grid and packed: (that grid, the pack's folder)."""
    root = tmp_path_factory.mktemp("trained")
    grid = Grid(TINY, root / "grid")
    grid.run(only="gear_assembly/train", log=lambda line: None)
    return grid, write_pack(grid, "gear_assembly", root / "pack", command="pytest tests/test_pack.py")


def _trained(grid: Grid) -> list[str]:
    return [c.name for c in grid.cells() if c.kind in ("encoder", "train")]


@pytest.mark.parametrize("summaries", [False, True])  # a notebook's grid; the command line's, with a results folder
def test_a_pack_installs_into_a_grid_that_recorded_the_same_demonstrations(packed, tmp_path, monkeypatch, summaries):
    trained, pack = packed
    description = read_pack(pack)
    assert description["cells"] == ["gear_assembly/demos", *_trained(trained)]
    assert not any(name.endswith(".pt") for name in description["files"])  # no optimizer checkpoints

    fresh = Grid(TINY, tmp_path / "class", results_dir=tmp_path / "results" if summaries else None)
    assert install_pack(fresh, pack).taken == []  # nothing before the demonstrations are recorded here
    fresh.run(only="gear_assembly/demos", log=lambda line: None)
    assert fresh.marker("gear_assembly/demos")["stamp"] != trained.marker("gear_assembly/demos")["stamp"]
    # Recording is deterministic: the demonstrations made here are the ones the pack's policies trained on.
    assert demos_digest(fresh.store("gear_assembly")) == description["demos_sha256"]

    installed = install_pack(fresh, pack)
    assert installed.taken == _trained(trained) and not installed.trains_here
    assert f"took {len(installed.taken)} trained cells (trained by `pytest tests/test_pack.py`" in installed.line
    assert fresh.marker("gear_assembly/demos")["stamp"] == trained.marker("gear_assembly/demos")["stamp"]
    assert not [c for c in fresh.pending() if c.kind in ("demos", "encoder", "train")]
    fresh.verify()  # with summaries: the ones taken are this grid's own
    monkeypatch.setattr(Grid, "_run_cell", lambda self, cell: pytest.fail(f"{cell.name} ran"))
    fresh.run(only="gear_assembly/train", log=lambda line: None)  # nothing trains
    assert install_pack(fresh, pack).taken == []  # and a second install takes nothing

    # The installed policies are the trained ones, each weight rounded to half precision.
    ours, theirs = (load_policy(g.task_dir("gear_assembly") / "fmt_seed0" / "policy") for g in (fresh, trained))
    for (name, a), (_, b) in zip(ours.state_dict().items(), theirs.state_dict().items()):
        assert a.dtype == torch.float32
        torch.testing.assert_close(a, b, rtol=2 ** -10, atol=1e-7, msg=name)
    assert any(not torch.equal(a, b) for a, b in zip(ours.parameters(), theirs.parameters()))


def test_a_pack_of_other_demonstrations_or_damaged_is_not_taken(packed, tmp_path):
    trained, pack = packed
    fresh = Grid(TINY, tmp_path / "class")
    fresh.run(only="gear_assembly/demos", log=lambda line: None)
    description = json.loads((pack / "pack.json").read_text())

    other = tmp_path / "other"  # the same pack, said to be trained on other demonstrations
    other.mkdir()
    for name in description["files"]:
        (other / name).parent.mkdir(parents=True, exist_ok=True)
        (other / name).write_bytes((pack / name).read_bytes())
    (other / "pack.json").write_text(json.dumps({**description, "demos_sha256": "0" * 64}))
    installed = install_pack(fresh, other)
    assert installed.taken == [] and installed.trains_here and "not those its policies were trained on" in installed.line
    assert fresh.marker("gear_assembly/demos")["stamp"] != trained.marker("gear_assembly/demos")["stamp"]

    weights = other / "gear_assembly" / "encoder" / "policy" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:-8])
    with pytest.raises(PackError, match="encoder/policy/model.safetensors: sha256 .* changed or damaged"):
        install_pack(fresh, other)
    weights.unlink()
    with pytest.raises(PackError, match="model.safetensors: listed in .*pack.json but missing"):
        read_pack(other)


def test_a_pack_needs_its_cells_trained(tmp_path):
    grid = Grid(TINY, tmp_path / "grid")
    grid.run(only="gear_assembly/demos", log=lambda line: None)
    with pytest.raises(PackError, match="cell gear_assembly/encoder is not done"):
        write_pack(grid, "gear_assembly", tmp_path / "pack", command="none")
    assert not (tmp_path / "pack").exists()


def test_the_shipped_class_pack_is_the_class_grids_own():
    """The pack in data/packs/class/ is intact, holds every trained cell of the class grid's gear
    column, and was trained on this checkout's code (else the class would train them again: run
    `manipforce-lite grid --profile class --only gear_assembly/train`, then `manipforce-lite pack`)."""
    pack = pack_dir("class")
    description = read_pack(pack)
    as_grid = Grid(GridSpec.from_profile(get_profile("class")), pack)  # the pack read as a grid root
    cells = [c for c in as_grid.cells() if c.kind in ("demos", "encoder", "train")]
    assert description["cells"] == [c.name for c in cells]
    for cell in cells:
        assert as_grid.is_done(cell), f"{cell.name}: packed with other settings than the class grid's"
        code = as_grid.marker(cell.name)["provenance"]["code"]
        assert code == cell_code(KINDS[cell.kind].code_groups, cell.task), f"{cell.name}: trained on other code"
    assert sum(f.stat().st_size for f in pack.rglob("*") if f.is_file()) < 25e6
