import dataclasses
import json
import time
from pathlib import Path

import pytest
import torch

from manipforce_lite.config import PROFILES, REPORT_SEEDS
from manipforce_lite import cells
from manipforce_lite.cluster import CellResources, run_on_ray
from manipforce_lite.costs import CostModel
from manipforce_lite.files import write_bytes_atomic
from manipforce_lite.grid import RATE_VARIANTS_HZ, BlindSearchSizes, Cell, Grid, GridSpec
from manipforce_lite.model import load_policy
from manipforce_lite.paper import FIG_8_RATES_HZ
from manipforce_lite.protocol import Protocol, ProtocolError, spec_dict
from manipforce_lite.sim.collect import TargetNoise
from manipforce_lite.train import TrainSpec

TINY = GridSpec(tasks=("gear_assembly",), ablation_tasks=("gear_assembly",), ablations=("no_embeddings",),
                rate_tasks=("gear_assembly",), rates=("ft_30hz",), n_training_seeds=1, n_demos=2, wrist_px=64,
                encoder=TrainSpec(steps=2, batch_size=4, warmup_steps=0, val_every=1, checkpoint_every=1),
                head=TrainSpec(steps=2, batch_size=4, warmup_steps=0, val_every=1, checkpoint_every=1),
                n_trials=2, max_duration_s=0.2, blind=BlindSearchSizes(n_points=2, first_seeds=1, keep=1, n_seeds=1))


def registered(grid: Grid) -> Grid:
    """``grid`` with its spec's protocol written where it looks for it (its report trials refuse to run without)."""
    Protocol.for_spec(grid.spec).save(grid.protocol_path)
    return grid


def test_every_cell_comes_after_what_it_needs():
    spec = dataclasses.replace(TINY, n_training_seeds=2, tasks=("gear_assembly", "open_lid"))
    cells = Grid(spec, "unused").cells()
    names = [c.name for c in cells]
    assert len(set(names)) == len(names)
    for k, cell in enumerate(cells):
        assert all(names.index(need) < k for need in cell.needs), cell
    trained = {c.method for c in cells if c.kind == "train" and c.task == "gear_assembly"}
    # FMT and RGB-only per training seed; the check, the ablation and the rate from the first seed.
    assert trained == {"rgb_only_seed0", "rgb_only_seed1", "fmt_seed0", "fmt_seed1", "rgb_proprio_seed0",
                       "no_embeddings_seed0", "ft_30hz_seed0"}
    assert {c.method for c in cells if c.kind == "train" and c.task == "open_lid"} == \
        {"rgb_only_seed0", "rgb_only_seed1", "fmt_seed0", "fmt_seed1", "rgb_proprio_seed0"}
    # One end-to-end run per task, whose frozen encoder every policy of the task trains on.
    assert [c.name for c in cells if c.kind == "encoder"] == ["gear_assembly/encoder", "open_lid/encoder"]
    for cell in cells:
        if cell.kind == "train":
            assert cell.needs == (f"{cell.task}/demos", f"{cell.task}/encoder"), cell


def test_grid_spec_refuses_what_it_cannot_run():
    with pytest.raises(ValueError, match="unknown"):
        dataclasses.replace(TINY, tasks=("gear_assembly", "juggling"))
    with pytest.raises(ValueError, match="ablation_tasks"):
        dataclasses.replace(TINY, ablation_tasks=("open_lid",))
    with pytest.raises(ValueError, match="rates"):
        dataclasses.replace(TINY, rates=("no_embeddings",))


def test_the_rate_variants_are_the_papers_fig_8_rates():

    assert tuple(sorted(RATE_VARIANTS_HZ.values())) == FIG_8_RATES_HZ
    assert RATE_VARIANTS_HZ["fmt"] == FIG_8_RATES_HZ[-1]


def test_profiles_give_grids():
    quick = GridSpec.from_profile(PROFILES["quick"])
    assert quick.tasks == quick.ablation_tasks == quick.rate_tasks == ("gear_assembly",)
    assert (quick.encoder.steps, quick.encoder.batch_size) == (PROFILES["quick"].training.steps,
                                                               PROFILES["quick"].training.batch_size)
    assert (quick.head.steps, quick.head.batch_size) == (2000, 64)
    full = GridSpec.from_profile(PROFILES["full"])
    assert set(full.rate_tasks) <= set(full.tasks)
    assert full.n_training_seeds == 3
    # The heads' model: the task's window and image size, and the lighter head.
    assert full.head_model("open_lid")["ft_window_s"] == 0.5
    assert "ft_window_s" not in full.head_model("gear_assembly")
    assert (full.head_model("gear_assembly")["dropout"], full.head_model("gear_assembly")["decoder_layers"]) == (0.0, 2)
    # A profile's recipe is its grid's levers, validated there.
    from manipforce_lite.config import Recipe

    recipe = Recipe(executor="replan_4", task_executors=(("battery_insertion", "vote"),), head_ft_patch=4,
                    task_head_options=(("battery_insertion", "action_mu", 20.0),))
    plain = GridSpec(tasks=("gear_assembly",))  # the recipe's defaults are the grid's own, field by field
    assert {f.name: getattr(Recipe(), f.name) for f in dataclasses.fields(Recipe)} == \
        {f.name: getattr(plain, f.name) for f in dataclasses.fields(Recipe)}
    chosen = GridSpec.from_profile(dataclasses.replace(PROFILES["full"], recipe=recipe))
    assert (chosen.executor, chosen.task_executors, chosen.head_ft_patch) == ("replan_4", (("battery_insertion", "vote"),), 4)
    assert chosen.head_options("battery_insertion") == {"action_mu": 20.0}
    assert chosen.head_options("open_lid") == {}
    first = GridSpec.from_profile(dataclasses.replace(PROFILES["full"], recipe=Recipe()))
    assert dataclasses.replace(chosen, executor="replan_8", task_executors=(), head_ft_patch=1, task_head_options=()) == first
    # The full profile's registered recipe: its two levers on battery insertion, anchored actions on disassembly.
    assert full.head_options("battery_insertion")["action_mu"] == 20.0 and full.head_training("battery_insertion").steps == 4000
    assert full.head_options("battery_disassembly")["actions"] == "anchored"
    for task in ("gear_assembly", "lan_plug_insertion", "open_lid", "box_flipping"):
        assert full.for_task(task) == first.for_task(task), task
    with pytest.raises(ValueError, match="task_head_options"):
        GridSpec.from_profile(dataclasses.replace(PROFILES["quick"], recipe=recipe))  # battery insertion is not quick's


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    root = tmp_path_factory.mktemp("grid")
    grid = registered(Grid(TINY, root, protocol=root / "protocol.json"))
    lines = []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as each cell of the Ray run below runs, so the two give the same bits
    try:
        ran = grid.run(log=lines.append)
    finally:
        torch.set_num_threads(threads)
    return grid, ran, lines


@pytest.mark.xdist_group("finished_grid")  # one worker builds the 30 s fixture
def test_a_grid_runs_every_cell_and_draws_its_tables(finished):
    grid, ran, lines = finished
    assert [c.name for c in ran] == [c.name for c in grid.cells()]
    assert all(done for _, done in grid.status())
    assert lines[0].startswith(f"[1/{len(ran)}] gear_assembly/demos (about")
    assert "h left with it" in lines[0]
    for cell in grid.cells():
        if cell.kind == "trials":
            trials = grid.trials(cell.task, cell.method)
            assert list(trials["seed"]) == REPORT_SEEDS.seeds(2)  # every method on the same report seeds
    tables = grid.tables()
    assert list(tables["table_i"]["method"]) == ["expert", "blind", "rgb_only", "fmt", "rgb_proprio"]
    assert list(tables["fig_7"]["method"]) == ["fmt", "no_embeddings"]
    assert list(tables["fig_8"]["ft_rate_hz"]) == [200.0, 30.0]
    reference = tables["table_i"].set_index("method")
    assert reference["mcnemar_p_vs_fmt"].isna()["fmt"]  # FMT is not contrasted with itself
    assert 0 <= reference.loc["rgb_only", "mcnemar_p_vs_fmt"] <= 1
    assert reference.loc["rgb_only", "pairs"] == 2
    paths = grid.write_tables()
    assert sorted(p.name for p in paths.values()) == ["fig_7.csv", "fig_8.csv", "table_i.csv", "tables.md"]
    assert "| gear_assembly |" in paths["markdown"].read_text()
    from manipforce_lite.viz import plot_grid_tables

    figure = plot_grid_tables(tables)
    table_ax, fig7_ax, fig8_ax = figure.axes
    assert len(table_ax.patches) == 5
    assert len(fig7_ax.patches) == 2  # one bar per method (one task)
    heights = sorted(p.get_height() for p in table_ax.patches)
    assert heights == sorted(tables["table_i"]["success_rate"])
    assert [t.get_text() for t in table_ax.get_xticklabels()] == ["gear_assembly"]
    # Every policy holds the frozen encoder of the task's end-to-end run.

    encoder = load_policy(grid.task_dir("gear_assembly") / "encoder" / "policy").image_encoder.state_dict()
    for method in ("rgb_only_seed0", "fmt_seed0"):
        held = load_policy(grid.task_dir("gear_assembly") / method / "policy").image_encoder.state_dict()
        for (name, a), b in zip(encoder.items(), held.values()):
            assert a.equal(b), (method, name)


@pytest.mark.xdist_group("finished_grid")  # one worker builds the 30 s fixture
def test_a_finished_grid_runs_nothing(finished):
    grid, _, _ = finished
    assert grid.pending() == []
    assert Grid(TINY, grid.root, protocol=grid.protocol_path).run(log=lambda line: None) == []


def _summaries(grid: Grid) -> dict[str, str]:
    """Every cell's summary files under the grid's root, a history without its run time (the one
    thing in them that differs from run to run)."""
    out = {}
    for cell in grid.cells():
        for name in grid.summary_files(cell):
            text = (grid.root / name).read_text()
            if name.endswith("history.json"):
                text = json.dumps({k: v for k, v in json.loads(text).items() if k != "seconds"})
            out[name] = text
    return out


@pytest.mark.xdist_group("finished_grid")
def test_the_grid_on_a_local_ray_cluster_writes_what_a_local_run_writes(finished, tmp_path):
    ray = pytest.importorskip("ray")

    local, _, _ = finished
    grid = registered(Grid(TINY, tmp_path / "runs", results_dir=tmp_path / "results"))
    lines = []
    ray.init(num_cpus=2, include_dashboard=False, object_store_memory=100 * 2**20, log_to_driver=False)
    try:
        ran = run_on_ray(grid, log=lines.append, resources=CellResources(demos=1, blind=1, encoder=1, train=1, trials=1))
        assert run_on_ray(grid, log=lines.append) == []  # finished: nothing runs again
    finally:
        ray.shutdown()
    assert sorted(c.name for c in ran) == sorted(c.name for c in grid.cells())
    for k, cell in enumerate(ran):  # each cell finished after what it needs
        assert set(cell.needs) <= {c.name for c in ran[:k]}, cell.name
    assert any(line == "gear_assembly/train/fmt_seed0: queued (1 CPU)" for line in lines)
    assert all(done for _, done in grid.status())  # verified: markers, manifest and summary files agree
    assert _summaries(grid) == _summaries(local)
    for name, table in local.tables().items():
        assert grid.tables()[name].equals(table), name
    marker = json.loads((grid.results_dir / "gear_assembly/done/train_fmt_seed0.json").read_text())
    assert marker["provenance"]["machine"]
    assert marker["work"] == {"units": 2 * 4, "unit": "head_window"}


@pytest.mark.xdist_group("finished_grid")
def test_the_grid_in_worker_processes_writes_what_a_local_run_writes(finished, tmp_path):
    from manipforce_lite.cluster import run_in_processes

    local, _, _ = finished
    grid = registered(Grid(TINY, tmp_path / "runs", results_dir=tmp_path / "results"))
    lines = []
    ones = CellResources(demos=1, blind=1, encoder=1, train=1, trials=1)
    ran = run_in_processes(grid, log=lines.append, n_cpus=2, resources=ones)
    assert run_in_processes(grid, log=lines.append, n_cpus=2) == []  # finished: nothing runs again
    assert sorted(c.name for c in ran) == sorted(c.name for c in grid.cells())
    for k, cell in enumerate(ran):  # each cell finished after what it needs
        assert set(cell.needs) <= {c.name for c in ran[:k]}, cell.name
    # Two one-CPU cells ran at once: a cell was queued while another was still running.
    queued_while_running = False
    running = set()
    for line in lines:
        name = line.split(":")[0]
        if ": queued" in line:
            queued_while_running |= bool(running)
            running.add(name)
        elif ": done in" in line:
            running.discard(name)
    assert queued_while_running
    marker = json.loads((grid.results_dir / "gear_assembly/done/trials_fmt_seed0.json").read_text())
    assert marker["provenance"]["torch_threads"] == 1  # its CPUs' worth of threads
    assert all(done for _, done in grid.status())
    assert _summaries(grid) == _summaries(local)
    for name, table in local.tables().items():
        assert grid.tables()[name].equals(table), name


def test_a_grid_with_workers_hands_its_resources_to_the_worker_processes(monkeypatch, tmp_path):
    from manipforce_lite import cluster

    asked = []
    monkeypatch.setattr(cluster, "run_in_processes", lambda grid, only, log, **options: asked.append(options) or [])
    side_by_side = CellResources(train=1)
    Grid(TINY, tmp_path, workers=2, resources=side_by_side).run()
    Grid(TINY, tmp_path, workers=2).run()
    assert [a["resources"] for a in asked] == [side_by_side, CellResources()]
    assert [a["n_cpus"] for a in asked] == [2, 2]


def test_worker_processes_fit_cells_to_the_cores():
    from manipforce_lite.cluster import _ProcessPool, run_in_processes

    pool = _ProcessPool(2, CellResources())
    try:
        train, trials = Cell("train", "gear_assembly", "fmt_seed0", "fmt"), Cell("trials", "gear_assembly", "expert")
        assert pool.request(train) == {"num_cpus": 2}
        assert pool.request(trials) == {"num_cpus": 1}
        one = {"num_cpus": 1}
        assert pool.fits(one, [one])
        assert not pool.fits(one, [one, one])
        assert not pool.fits({"num_cpus": 2}, [one])
        assert pool.fits({"num_cpus": 2}, [])
    finally:
        pool.executor.shutdown()
    single = _ProcessPool(1, CellResources())
    assert single.request(train) == {"num_cpus": 1}  # capped at the machine's cores: it runs alone
    single.executor.shutdown()
    with pytest.raises(ValueError, match="n_cpus must be at least 1"):
        run_in_processes(Grid(TINY, "unused"), n_cpus=0)
    with pytest.raises(ValueError, match="workers must be at least 1"):
        Grid(TINY, "unused", workers=0)


class _SlowLookingGrid(Grid):
    """Cells that write their summary files at once but are estimated at an hour each (module
    level: worker processes unpickle it by name)."""

    def _run_cell(self, cell):
        return _fake_run([])(self, cell)

    def estimate_s(self, cell, rates=None):
        return 3600.0


def test_worker_processes_start_no_cell_past_the_budget(tmp_path):
    from manipforce_lite.cluster import run_in_processes

    grid = registered(_SlowLookingGrid(TINY, tmp_path / "runs", results_dir=tmp_path / "results"))
    lines = []
    ran = run_in_processes(grid, log=lines.append, n_cpus=2, budget_s=60.0)
    assert [c.name for c in ran] == ["gear_assembly/demos"]  # the first always starts
    assert any(line.endswith("would pass the budget of 0.0 h; run again to continue") for line in lines)
    assert grid.pending()[0].name != "gear_assembly/demos"  # a rerun continues after it


def _fake_run(calls):
    """A cell that only counts, and writes the small files its summary holds (a trials cell: one
    failed trial per report seed)."""
    def run(self, cell):
        calls.append(cell.name)
        for name in self.summary_files(cell):
            (self.root / name).parent.mkdir(parents=True, exist_ok=True)
            text = json.dumps({"cell": cell.name}) if name.endswith(".json") else f"{cell.name}\n"
            if cell.kind == "trials":
                text = "seed,success,lenient_success,damage,mean_force_n,peak_force_n,time_to_success_s\n" + "".join(
                    f"{seed},False,False,,0.0,0.0,\n" for seed in self.spec.report_seeds())
            write_bytes_atomic(self.root / name, text.encode())  # as the real cells do
        return "ok"
    return run


@pytest.fixture
def fake(tmp_path, monkeypatch):
    """A grid whose cells run instantly (they only count): for the bookkeeping of what runs."""
    calls = []
    monkeypatch.setattr(Grid, "_run_cell", _fake_run(calls))
    grid = registered(Grid(TINY, tmp_path / "runs", results_dir=tmp_path / "results", about={"profile": "tiny"}))
    grid.run(log=lambda line: None)
    calls.clear()
    return grid, calls


def test_a_run_without_results_is_summarized_afterwards_as_a_run_with_them(fake, monkeypatch, tmp_path):
    summarized, _ = fake
    monkeypatch.setattr(Grid, "_run_cell", _fake_run([]))
    chapters = Grid(TINY, tmp_path / "chapters", protocol=summarized.protocol_path)  # no results folder
    chapters.run(log=lambda line: None)
    later = Grid(TINY, chapters.root, results_dir=tmp_path / "shipped", protocol=summarized.protocol_path)
    assert all(later.records.summary(c.name) is None for c in later.cells())  # done under root, not summarized
    taken = later.summarize_local()
    assert taken == [c.name for c in later.cells()]
    assert later.summarize_local() == []  # each once
    assert all(done for _, done in later.status())  # verified: manifest, markers and files agree
    ours, theirs = ({p.relative_to(g.results_dir): p.read_bytes() for p in (g.results_dir / "gear_assembly").rglob("*.csv")}
                    for g in (later, summarized))
    assert ours == theirs and ours  # the same trials files as a run that summarized as it went
    with pytest.raises(ValueError, match="needs a results_dir"):
        chapters.summarize_local()
    elsewhere = Grid(TINY, chapters.root, results_dir=tmp_path / "unregistered", protocol=tmp_path / "none.json")
    with pytest.raises(ProtocolError):  # report trials are shipped only under the committed protocol
        elsewhere.summarize_local()


def _guide_blocks(heading: str) -> list[str]:
    """The python code blocks of ``docs/extending.md`` under ``heading``."""
    text = (Path(__file__).parents[1] / "docs" / "extending.md").read_text()
    section = text.split(f"## {heading}\n", 1)[1].split("\n## ", 1)[0]
    return [block.split("\n```", 1)[0] for block in section.split("```python\n")[1:]]


def test_the_extending_guides_cell_kind_plans_runs_and_restores(fake, monkeypatch, tmp_path):

    grid, calls = fake
    monkeypatch.setitem(cells.KINDS, "counts", None)  # the guide's registration is undone after the test
    namespace = {}
    for block in _guide_blocks("A grid cell kind"):
        exec(block, namespace)
    (counts,) = grid.pending()
    assert counts.name == "gear_assembly/counts"
    assert len(counts.needs) == 7  # expert, blind and 5 policies
    assert grid.estimate_s(counts) == pytest.approx(7 * 0.01)
    assert [c.name for c in grid.run(log=lambda line: None)] == [counts.name]
    assert calls == [counts.name]
    marker = json.loads((grid.results_dir / "gear_assembly/done/counts.json").read_text())
    assert marker["work"] == {"units": 7, "unit": "trials_file"}
    assert list(marker["files"]) == ["gear_assembly/counts.json"]
    assert all(done for _, done in grid.status())  # summarized and verified like the built-in kinds
    # Its own work (the fixture's cells only count): every fake trial failed.
    assert json.loads(cells.KINDS["counts"].run(grid, counts)) == {c.rsplit("/", 1)[1]: 0 for c in counts.needs}
    # Restorable: a fresh machine copies it back from the summary instead of running it.
    fresh = Grid(TINY, tmp_path / "elsewhere", results_dir=grid.results_dir)
    assert fresh.restores(counts, fresh=False)
    fresh.restore(counts)
    assert (fresh.root / "gear_assembly/counts.json").exists()
    assert fresh.records.local(counts.name) == marker
    # More trials change its settings and its inputs: it runs again after them.
    more = Grid(dataclasses.replace(TINY, n_trials=3), grid.root, protocol=grid.protocol_path)
    assert more.pending()[-1].name == counts.name


def test_a_changed_setting_reruns_the_cell_and_everything_downstream(fake):
    grid, calls = fake
    longer_heads = dataclasses.replace(TINY, head=dataclasses.replace(TINY.head, steps=3))
    heads = ["rgb_only_seed0", "fmt_seed0", "rgb_proprio_seed0", "no_embeddings_seed0", "ft_30hz_seed0"]
    expected = [f"gear_assembly/train/{m}" for m in heads] + [f"gear_assembly/trials/{m}" for m in heads]
    local = lambda spec: Grid(spec, grid.root, protocol=grid.root / "protocol.json")  # noqa: E731
    assert [c.name for c in local(longer_heads).pending()] == expected
    # Report trials of a changed design run only once it is registered...
    with pytest.raises(ValueError, match=r"protocol.json: no protocol file"):
        local(longer_heads).run(log=lambda line: None)
    Protocol.for_spec(TINY).save(grid.root / "protocol.json")
    with pytest.raises(ValueError, match=r"protocol.json: the grid differs from its protocol in head.steps: protocol 2, grid 3"):
        local(longer_heads).run(log=lambda line: None)
    assert calls == []  # refused before any cell ran
    registered(local(longer_heads)).run(log=lambda line: None)
    assert calls == expected
    calls.clear()
    more_trials = dataclasses.replace(longer_heads, n_trials=3)
    registered(local(more_trials)).run(log=lambda line: None)
    assert calls == [c.name for c in grid.cells() if c.kind == "trials"]
    calls.clear()
    registered(local(dataclasses.replace(more_trials, n_demos=3))).run(log=lambda line: None)
    assert calls == [c.name for c in grid.cells() if c.kind != "trials" or c.method != "expert"]
    # ... and never into the results of another design: that manifest is another grid's.
    with pytest.raises(ValueError, match=r"results/manifest.json: the manifest of another grid \(its spec differs in \['head'\]\)"):
        Grid(longer_heads, grid.root, grid.results_dir).status()


def test_an_interrupted_grid_continues_where_it_stopped(fake, monkeypatch):
    grid, calls = fake
    grid.forget([f"gear_assembly/trials/{m}" for m in ("expert", "blind", "fmt_seed0")])

    def power_cut(self, cell):
        if cell.method == "blind":
            raise RuntimeError("power cut")
        return _fake_run(calls)(self, cell)

    monkeypatch.setattr(Grid, "_run_cell", power_cut)
    with pytest.raises(RuntimeError, match="power cut"):
        grid.run(log=lambda line: None)
    assert calls == ["gear_assembly/trials/expert"]  # finished before the cut, kept
    monkeypatch.setattr(Grid, "_run_cell", _fake_run(calls))
    calls.clear()
    grid.run(log=lambda line: None)
    assert calls == ["gear_assembly/trials/blind", "gear_assembly/trials/fmt_seed0"]


def test_only_runs_the_cells_asked_for_and_what_they_need(fake):
    grid, calls = fake
    grid = Grid(TINY, grid.root, protocol=grid.protocol_path)  # no summaries: what is under root is all there is
    for name in ("demos", "trials_expert"):
        (grid.task_dir("gear_assembly") / "done" / f"{name}.json").unlink()
    grid.run(only="trials/expert", log=lambda line: None)
    assert calls == ["gear_assembly/trials/expert"]  # the expert needs no demonstrations
    calls.clear()
    grid.run(only="train/fmt_seed0", log=lambda line: None)
    assert calls == ["gear_assembly/demos", "gear_assembly/encoder", "gear_assembly/train/fmt_seed0"]


def test_progress_estimates_from_the_finished_cells(fake):
    grid, _ = fake
    rates = grid.seconds_per_unit()
    variants = ("rgb_only", "fmt", "rgb_proprio", "no_embeddings", "ft_30hz")
    heads = {f"head_window/{v}" for v in variants} | {f"head_window/gear_assembly/{v}" for v in variants}
    trials = {f"trial/{m}" for m in ("expert", "blind", "policy")} | \
        {f"trial/gear_assembly/{m}" for m in ("expert", "blind", "policy")}
    once = {f"{unit}/gear_assembly" for unit in ("demo", "blind_trial", "encoder_window")}
    assert set(rates) == {"demo", "blind_trial", "encoder_window", "head_window", "trial"} | heads | trials | once
    assert all(0 <= r < 1e-2 for r in rates.values())  # the instant fake cells, not the priors
    fmt = next(c for c in grid.cells() if c.method == "fmt_seed0")
    # The most specific rate counts: the task's variant's, then the variant's.
    windows = TINY.head.steps * TINY.head.batch_size
    assert grid.estimate_s(fmt, {**rates, "head_window/gear_assembly/fmt": 1.0}) == windows
    del rates["head_window/gear_assembly/fmt"]
    assert grid.estimate_s(fmt, {**rates, "head_window/fmt": 2.0}) == 2 * windows
    lines = []
    grid.forget(["gear_assembly/trials/expert"])
    grid.run(log=lines.append)
    assert lines[0].startswith("[1/1] gear_assembly/trials/expert (about 0 min; 0.0 h left")


def test_a_broken_marker_is_named(fake):
    grid, _ = fake
    marker = grid.results_dir / "gear_assembly" / "done" / "blind.json"
    marker.write_text(marker.read_text()[:10])
    with pytest.raises(ValueError, match="blind.json"):
        grid.status()


def test_summaries_carry_a_grid_to_a_fresh_machine(fake, tmp_path):
    grid, calls = fake
    # Each finished cell left its summary: marker, blind script, histories, trials; and a manifest.
    summary = grid.results_dir / "gear_assembly"
    assert {p.name for p in (summary / "trials").iterdir()} == {f"{c.method}.csv" for c in grid.cells() if c.kind == "trials"}
    assert (summary / "blind.json").exists()
    assert (summary / "encoder" / "history.json").exists()
    assert (summary / "fmt_seed0" / "history.json").exists()
    assert not (summary / "demos.zarr").exists()
    manifest = json.loads((grid.results_dir / "manifest.json").read_text())
    assert manifest["profile"] == "tiny"
    assert manifest["report_seeds"] == [REPORT_SEEDS.start, REPORT_SEEDS.start + 1]
    assert set(manifest["cells"]) == {c.name for c in grid.cells()}
    assert manifest["machine"]["cpu_count"] >= 1
    assert (grid.results_dir / "table_i.csv").exists()  # the tables, rewritten after every trials cell
    # A fresh checkout with the summaries: everything is done, nothing runs, the tables are there.
    fresh = Grid(TINY, tmp_path / "fresh", results_dir=grid.results_dir)
    assert all(done for _, done in fresh.status())
    assert fresh.pending() == []
    assert fresh.trials("gear_assembly", "fmt_seed0") is not None
    # Trials to redo there: they run again, on the policies trained again with the same settings
    # (they keep their stamps, so the summaries stay valid); the blind script is restored.
    more = Grid(TINY, tmp_path / "fresh", results_dir=grid.results_dir)
    more.forget([c.name for c in grid.cells() if c.kind == "trials"])
    lines = []
    ran = more.run(log=lines.append)
    trials = [c.name for c in grid.cells() if c.kind == "trials"]
    rebuilt = [c.name for c in grid.cells() if c.kind in ("demos", "encoder", "train")]
    assert calls == rebuilt + trials
    assert [c.name for c in ran] == [c.name for c in grid.cells()]
    assert json.loads((tmp_path / "fresh" / "gear_assembly" / "blind.json").read_text()) == {"cell": "gear_assembly/blind"}
    assert any("rebuilt from its summary" in line for line in lines)
    assert any("rebuilt as its summary records (gear_assembly/encoder/history.json the same)" in line for line in lines)
    local = json.loads((tmp_path / "fresh" / "gear_assembly" / "done" / "encoder.json").read_text())
    assert local["rebuilt"] == {"differs_from_summary": []}
    before = json.loads((summary / "done" / "encoder.json").read_text())
    assert before["settings"] == more.settings(next(c for c in more.cells() if c.kind == "encoder"))
    assert all(done for _, done in more.status())
    assert more.pending() == []


def test_a_rebuilt_training_says_when_its_history_is_not_its_summarys(fake, monkeypatch, tmp_path):
    grid, _ = fake
    losses = iter([[0.5, 0.25], [0.5, 0.25], [0.5, 0.3]])  # the summarized run, then two rebuilds

    def train(self, cell):
        detail = _fake_run([])(self, cell)
        if cell.kind == "train":
            history = {"step": [0, 1], "loss": next(losses), "seconds": [time.perf_counter()] * 2}
            write_bytes_atomic(self.root / self.summary_files(cell)[0], json.dumps(history).encode())
        return detail

    monkeypatch.setattr(Grid, "_run_cell", train)
    head = "gear_assembly/train/fmt_seed0"
    grid.forget([head])
    grid.run(log=lambda line: None)
    for run in ("same", "other"):  # a fresh machine redoes the head for its trials
        fresh = Grid(TINY, tmp_path / run, results_dir=grid.results_dir)
        fresh.forget(["gear_assembly/trials/fmt_seed0"])
        lines = []
        fresh.run(log=lines.append)
        rebuilt = json.loads((fresh.root / "gear_assembly" / "done" / "train_fmt_seed0.json").read_text())["rebuilt"]
        history = "gear_assembly/fmt_seed0/history.json"
        if run == "same":  # only the wall-clock seconds differ
            assert rebuilt == {"differs_from_summary": []}
        else:
            assert rebuilt == {"differs_from_summary": [history]}
            assert f"    rebuilt, but unlike its summary: {history}" in lines


def test_a_grid_adopts_anothers_finished_cells_only_where_settings_and_code_are_its_own(fake, tmp_path):
    study, calls = fake
    base = study.root
    stale = base / "gear_assembly" / "done" / "train_rgb_only_seed0.json"
    marker = json.loads(stale.read_text())
    marker["provenance"]["code"]["model"] = "0" * 16  # trained on other model code than this checkout's
    stale.write_text(json.dumps(marker))
    report = registered(Grid(TINY, tmp_path / "report", results_dir=tmp_path / "report_results"))
    taken = report.adopt(base)
    trained = [c.name for c in report.cells() if c.kind == "train"]
    assert taken == ["gear_assembly/demos", "gear_assembly/blind", "gear_assembly/encoder",
                     *[n for n in trained if "rgb_only" not in n]]
    history = Path("gear_assembly") / "fmt_seed0" / "history.json"
    assert (report.root / history).stat().st_ino == (base / history).stat().st_ino  # linked, not copied
    assert (report.results_dir / history).exists() and (report.results_dir / "manifest.json").exists()
    report.verify()  # the summaries it took are its own now
    assert {c.name for c in report.pending() if c.kind != "trials"} == {"gear_assembly/train/rgb_only_seed0"}
    report.run(log=lambda line: None)
    assert "gear_assembly/encoder" not in calls and "gear_assembly/train/rgb_only_seed0" in calls
    assert report.adopt(base) == []  # done cells are kept
    # Other head settings: the demonstrations and the encoder are taken, no head.
    longer = Grid(dataclasses.replace(TINY, head_horizon=16), tmp_path / "horizon16")
    assert longer.adopt(base, kinds=("demos", "encoder", "train")) == ["gear_assembly/demos", "gear_assembly/encoder"]


def test_the_estimate_made_before_a_grid_ran_is_set_beside_what_its_cells_recorded(fake, tmp_path):
    done, _ = fake
    prior = tmp_path / "prior"  # an earlier grid of the same sizes, each cell 100 s
    for path in done.results_dir.glob("*/done/*.json"):
        (prior / path.relative_to(done.results_dir)).parent.mkdir(parents=True, exist_ok=True)
        (prior / path.relative_to(done.results_dir)).write_text(json.dumps({**json.loads(path.read_text()), "seconds": 100.0}))
    checked = Grid(TINY, done.root, results_dir=done.results_dir, prior=prior)
    check = CostModel(checked).prior_check()
    cells_by_kind = {}
    for cell in checked.cells():
        cells_by_kind.setdefault(cell.kind, []).append(checked.marker(cell.name)["seconds"])
    assert set(check) == {*cells_by_kind, "grid"}
    for kind, recorded in cells_by_kind.items():
        assert check[kind] == pytest.approx((100.0 * len(recorded), sum(recorded)))
    assert check["grid"] == pytest.approx((100.0 * len(checked.cells()), sum(map(sum, cells_by_kind.values()))))
    # A cell forgotten: the rest's estimate now is at the grid's own rates, not the prior's.
    trials = next(c for c in checked.cells() if c.kind == "trials" and c.method == "fmt_seed0")
    checked.forget([trials.name])
    model = CostModel(checked)
    partial = model.prior_check()
    recorded = sum(checked.marker(c.name)["seconds"] for c in checked.cells() if checked.is_done(c))
    assert partial["grid"][1] == pytest.approx(recorded + model.estimate_s(trials, model.seconds_per_unit()))
    assert partial["grid"][1] != pytest.approx(recorded + model.estimate_s(trials, model.seconds_per_unit(own=False)))
    # Before any cell has run, the estimate then and now are the same.
    fresh = CostModel(Grid(TINY, tmp_path / "fresh", prior=prior)).prior_check()
    assert list(fresh) == ["grid"] and fresh["grid"][0] == pytest.approx(fresh["grid"][1]) == pytest.approx(
        100.0 * len(checked.cells()))


def test_an_earlier_grid_estimates_a_new_one_per_task_and_variant(fake, tmp_path):
    done, _ = fake  # its summaries: every cell's recorded seconds and work
    for path in done.results_dir.glob("*/done/*.json"):  # say each cell took 100 s
        marker = json.loads(path.read_text())
        path.write_text(json.dumps({**marker, "seconds": 100.0}))
    bigger = dataclasses.replace(TINY, n_trials=4, head=dataclasses.replace(TINY.head, steps=6))
    fresh = Grid(bigger, tmp_path / "fresh", prior=done.results_dir)
    rates = fresh.seconds_per_unit()
    by_name = {c.name: c for c in fresh.cells()}
    assert fresh.estimate_s(by_name["gear_assembly/train/fmt_seed0"], rates) == pytest.approx(300.0)  # 3x the steps
    assert fresh.estimate_s(by_name["gear_assembly/trials/expert"], rates) == pytest.approx(200.0)  # 2x the trials
    assert fresh.estimate_s(by_name["gear_assembly/demos"], rates) == pytest.approx(100.0)
    # A task the prior never ran takes the prior's rate of the variant, not the constant.
    other = Grid(dataclasses.replace(bigger, tasks=("open_lid",), ablation_tasks=(), rate_tasks=()), tmp_path / "o",
                 prior=done.results_dir)
    fmt = next(c for c in other.cells() if c.method == "fmt_seed0")
    assert other.estimate_s(fmt) == pytest.approx(300.0)
    # Priors in order: a rate the first lacks (an FMT head: it ran only RGB-only's) comes from the next,
    # before the first's rate of the kind as a whole (RGB-only's, a fraction of FMT's).
    rgb_only = tmp_path / "rgb_only_only"
    for path in done.results_dir.glob("*/done/*.json"):
        if "fmt" not in path.name:
            marker = json.loads(path.read_text())
            seconds = 10.0 if "rgb_only" in path.name else marker["seconds"]
            (rgb_only / path.relative_to(done.results_dir)).parent.mkdir(parents=True, exist_ok=True)
            (rgb_only / path.relative_to(done.results_dir)).write_text(json.dumps({**marker, "seconds": seconds}))
    chained = Grid(bigger, tmp_path / "chained", prior=(rgb_only, done.results_dir))
    by_name = {c.name: c for c in chained.cells()}
    assert chained.estimate_s(by_name["gear_assembly/train/fmt_seed0"]) == pytest.approx(300.0)
    assert chained.estimate_s(by_name["gear_assembly/train/rgb_only_seed0"]) == pytest.approx(30.0)
    alone = Grid(bigger, tmp_path / "alone", prior=rgb_only)
    assert alone.estimate_s(next(c for c in alone.cells() if c.method == "fmt_seed0")) != pytest.approx(300.0)


def test_a_budget_stops_before_a_cell_that_would_not_fit(fake, monkeypatch):
    grid, calls = fake
    slow = registered(Grid(dataclasses.replace(TINY, n_demos=3), grid.root, protocol=grid.root / "protocol.json"))
    monkeypatch.setattr(Grid, "estimate_s", lambda self, cell, rates=None: 3600.0)  # an hour each
    lines = []
    ran = slow.run(log=lines.append, budget_s=0.5 * 3600)
    assert [c.name for c in ran] == ["gear_assembly/demos"]  # the first always runs; the second would end past 0.5 h
    assert lines[-1].startswith("stopping before gear_assembly/blind")
    assert slow.pending()[0].name == "gear_assembly/blind"


def test_table_i_pools_the_training_seeds(tmp_path, monkeypatch):
    import pandas as pd

    monkeypatch.setattr(Grid, "_run_cell", _fake_run([]))
    spec = dataclasses.replace(TINY, n_training_seeds=2, n_trials=4)
    grid = registered(Grid(spec, tmp_path, protocol=tmp_path / "protocol.json"))
    grid.run(log=lambda line: None)

    def trials(method, successes, observed=(True, True, None, False)):
        pd.DataFrame({"seed": spec.report_seeds(), "success": successes, "lenient_success": successes, "damage": "",
                      "mean_force_n": 0.0, "peak_force_n": 0.0, "time_to_success_s": None,
                      "event_observed": observed}).to_csv(grid.trials_path("gear_assembly", method), index=False)

    trials("fmt_seed0", [True] * 4)
    trials("fmt_seed1", [True, True, True, False])
    trials("rgb_only_seed0", [False] * 4)
    trials("rgb_only_seed1", [False, False, False, True])
    table = grid.tables()["table_i"].set_index("method")
    assert table.loc["fmt", ["successes", "trials", "per_seed", "training_seeds"]].tolist() == [7, 8, "4 3", 2]
    assert table.loc["fmt", "events_observed"] == pytest.approx(4 / 6)  # a trial without an event counts not
    assert table.loc["rgb_only", ["successes", "trials", "per_seed"]].tolist() == [1, 8, "0 1"]
    # Stratified by training seed: 4 + 3 pairs only FMT succeeds, 0 + 1 only RGB-only.
    rgb = table.loc["rgb_only"]
    assert rgb["mcnemar_p_vs_fmt"] == pytest.approx(2 * 9 / 256)
    assert rgb["pairs"] == 8
    assert rgb["difference_vs_fmt"] == pytest.approx(-6 / 8)
    assert (rgb["difference_low"], rgb["difference_high"]) == (pytest.approx(-1.0), pytest.approx(-0.5))
    assert 0 < rgb["power_at_min_effect"] < 0.8
    assert rgb["detectable_effect"] > 0.2  # 8 pairs detect little
    # The blind script (untrained) is paired with every FMT seed's trials: 8 pairs.
    assert table.loc["blind", "pairs"] == 8
    assert pd.isna(table.loc["fmt", "mcnemar_p_vs_fmt"])


def test_tables_refuse_to_pool_cells_that_ran_on_different_code(fake):
    grid, _ = fake
    local = Grid(TINY, grid.root, protocol=grid.root / "protocol.json")
    local.tables()  # every cell ran on the same code
    marker_path = grid.root / "gear_assembly" / "done" / "trials_blind.json"
    marker = json.loads(marker_path.read_text())
    assert marker["provenance"]["code"]["task"]
    assert marker["provenance"]["machine"]["cpu_count"] >= 1
    marker["provenance"]["code"]["executor"] = "0" * 16  # the executor changed after the other trials
    marker_path.write_text(json.dumps(marker))
    with pytest.raises(ValueError, match=r"gear_assembly: cells ran on different 'executor' code .*gear_assembly/trials/blind"):
        local.tables()
    Protocol.for_spec(TINY, declared_code_changes=[{"group": "executor", "tasks": ["gear_assembly"],
                                                    "reason": "a test"}]).save(grid.root / "protocol.json")
    assert len(local.tables()["table_i"]) == 5  # declared: pooled
    del marker["provenance"]
    marker_path.write_text(json.dumps(marker))
    with pytest.raises(ValueError, match="trials/blind: its marker records no code hash"):
        local.tables()


def test_demonstration_noise_is_a_setting_of_the_demos_only_where_there_is_some():

    plain = Grid(TINY, "unused")
    assert plain.settings(plain.cells()[0])["n_demos"] == 2
    assert "demo_noise" not in plain.settings(plain.cells()[0])
    noisy_spec = dataclasses.replace(TINY, demo_noise=TargetNoise(amplitude_m=0.002, fraction=0.3))
    noisy = Grid(noisy_spec, "unused")
    assert noisy.settings(noisy.cells()[0])["demo_noise"]["amplitude_m"] == 0.002
    assert GridSpec.from_dict(spec_dict(noisy_spec)) == noisy_spec
    full = dataclasses.replace(PROFILES["full"], demos=dataclasses.replace(PROFILES["full"].demos, dart_fraction=0.3,
                                                                            dart_amplitude_m=0.002))
    assert GridSpec.from_profile(full).demo_noise == TargetNoise(amplitude_m=0.002, fraction=0.3)


def test_the_recipes_levers_change_the_heads_settings_only_where_set():
    plain = Grid(TINY, "unused")
    head = next(c for c in plain.cells() if c.kind == "train")
    assert not {"horizon", "fine_tune_encoder", "ft_patch"} & set(plain.settings(head))
    levers = dataclasses.replace(TINY, head_horizon=16, ft_windows_s=(("gear_assembly", 0.25),),
                                 fine_tune_tasks=("gear_assembly",), head_ft_patch=4)
    grid = Grid(levers, "unused")
    settings = grid.settings(next(c for c in grid.cells() if c.kind == "train"))
    assert (settings["horizon"], settings["ft_window_s"], settings["fine_tune_encoder"], settings["ft_patch"]) == \
        (16, 0.25, True, 4)
    assert "horizon" not in grid.settings(next(c for c in grid.cells() if c.kind == "encoder"))

    assert GridSpec.from_dict(spec_dict(levers)) == levers
    with pytest.raises(ValueError, match="must name tasks"):
        dataclasses.replace(TINY, fine_tune_tasks=("open_lid",))


def test_a_task_executor_replaces_the_grids_for_that_task_alone():
    two = dataclasses.replace(TINY, tasks=("gear_assembly", "open_lid"))
    per_task = Grid(dataclasses.replace(two, task_executors=(("gear_assembly", "vote"),)), "unused")
    settings = {c.name: per_task.settings(c) for c in per_task.cells() if c.kind in ("trials", "blind")}
    assert settings["gear_assembly/trials/fmt_seed0"]["executor"] == "vote"
    assert settings["gear_assembly/blind"]["executor"] == "vote"
    assert "executor" not in settings["open_lid/trials/fmt_seed0"]
    assert per_task.spec.rollout_spec("gear_assembly").gripper_vote is not None
    assert per_task.spec.rollout_spec("open_lid").gripper_vote is None
    assert GridSpec.from_dict(spec_dict(per_task.spec)) == per_task.spec
    # One task's cells (the notebooks' grid) keep that task's choices and drop the others'.
    both = dataclasses.replace(two, task_executors=(("gear_assembly", "vote"), ("open_lid", "replan_4")),
                               ft_windows_s=(("open_lid", 0.25),), fine_tune_tasks=("open_lid",))
    gear, lid = both.for_task("gear_assembly"), both.for_task("open_lid")
    assert (gear.task_executors, gear.ft_windows_s, gear.fine_tune_tasks) == ((("gear_assembly", "vote"),), (), ())
    assert (lid.task_executors, lid.ft_windows_s, lid.fine_tune_tasks) == \
        ((("open_lid", "replan_4"),), (("open_lid", 0.25),), ("open_lid",))
    # The same cells, with the same settings, as the whole grid's.
    assert all(Grid(lid, "b").settings(c) == Grid(both, "a").settings(c) for c in Grid(lid, "b").cells())
    with pytest.raises(ValueError, match="must name tasks"):
        dataclasses.replace(TINY, task_executors=(("open_lid", "vote"),))
    with pytest.raises(ValueError, match="each once"):
        dataclasses.replace(TINY, task_executors=(("gear_assembly", "vote"), ("gear_assembly", "replan_4")))
    with pytest.raises(ValueError, match="replan_12 of gear_assembly runs more actions"):
        dataclasses.replace(TINY, task_executors=(("gear_assembly", "replan_12"),))


def test_a_task_head_option_trains_that_tasks_heads_alone():
    two = dataclasses.replace(TINY, tasks=("gear_assembly", "open_lid"))
    spec = dataclasses.replace(two, task_head_options=(("open_lid", "action_mu", 20.0), ("open_lid", "event_repeats", 4.0)))
    grid = Grid(spec, "unused")
    heads = {c.name: grid.settings(c) for c in grid.cells() if c.kind in ("train", "encoder")}
    lid = heads["open_lid/train/fmt_seed0"]
    assert (lid["action_mu"], lid["event_repeats"], lid["event_lead_s"]) == (20.0, 4, 1.0)
    assert isinstance(lid["event_repeats"], int)
    for name in ("gear_assembly/train/fmt_seed0", "open_lid/encoder"):
        assert not {"action_mu", "event_repeats", "event_lead_s"} & set(heads[name]), name
    # The gear's cells are the plain grid's, setting for setting.
    plain = Grid(two, "other")
    assert heads["gear_assembly/train/fmt_seed0"] == \
        plain.settings(next(c for c in plain.cells() if c.name == "gear_assembly/train/fmt_seed0"))
    assert spec.for_task("gear_assembly").task_head_options == ()
    assert spec.for_task("open_lid").task_head_options == spec.task_head_options
    assert GridSpec.from_dict(spec_dict(spec)) == spec
    for bad in ((("open_lid", "lr", 1.0),), (("box_flipping", "action_mu", 1.0),), (("open_lid", "event_repeats", 2.5),),
                (("open_lid", "action_quantile", 0.5),), (("open_lid", "action_mu", -1.0),)):
        with pytest.raises(ValueError, match="must name a task"):
            dataclasses.replace(two, task_head_options=bad)
    with pytest.raises(ValueError, match="each task's option once"):
        dataclasses.replace(two, task_head_options=(("open_lid", "action_mu", 1.0), ("open_lid", "action_mu", 2.0)))


def test_a_tasks_head_steps_train_that_tasks_heads_alone():
    two = dataclasses.replace(TINY, tasks=("gear_assembly", "open_lid"))
    spec = dataclasses.replace(two, task_head_steps=(("open_lid", 5),))
    grid, plain = Grid(spec, "unused"), Grid(two, "other")
    cells = {c.name: c for c in grid.cells()}
    lid = grid.settings(cells["open_lid/train/fmt_seed0"])
    assert lid["train"] == {**plain.settings(cells["open_lid/train/fmt_seed0"])["train"], "steps": 5}
    head = cells["open_lid/train/fmt_seed0"]
    assert grid.estimate_s(head) == pytest.approx(2.5 * plain.estimate_s(head))  # 5 steps, against 2
    for name in ("gear_assembly/train/fmt_seed0", "open_lid/encoder"):
        assert grid.settings(cells[name]) == plain.settings(cells[name]), name
    assert spec.for_task("gear_assembly").task_head_steps == ()
    assert GridSpec.from_dict(spec_dict(spec)) == spec
    for bad in ((("box_flipping", 5),), (("open_lid", 0),), (("open_lid", 5), ("open_lid", 6))):
        with pytest.raises(ValueError, match="task_head_steps"):
            dataclasses.replace(two, task_head_steps=bad)


def test_the_executor_is_a_setting_of_the_trials_only_where_set():
    plain = Grid(TINY, "unused")
    trials = next(c for c in plain.cells() if c.kind == "trials")
    assert "executor" not in plain.settings(trials)
    assert plain.spec.rollout_spec("gear_assembly").n_action_steps == 8
    voted = Grid(dataclasses.replace(TINY, executor="official"), "unused")
    assert voted.settings(trials)["executor"] == "official"
    assert voted.spec.rollout_spec("gear_assembly").gripper_vote is not None
    assert voted.spec.rollout_spec("gear_assembly").max_duration_s == 0.2
    with pytest.raises(ValueError, match="unknown executor"):
        dataclasses.replace(TINY, executor="fastest")
    with pytest.raises(ValueError, match="more actions a call than the heads' horizon"):
        dataclasses.replace(TINY, executor="replan_12")
    assert dataclasses.replace(TINY, executor="replan_12", head_horizon=16).executor == "replan_12"
    batched = Grid(dataclasses.replace(TINY, trial_envs=8), "unused")
    by_method = {c.method: batched.settings(c) for c in batched.cells() if c.kind == "trials"}
    assert by_method["fmt_seed0"]["trial_envs"] == 8
    assert "trial_envs" not in by_method["blind"]
    assert "trial_envs" not in plain.settings(trials)
    # Padded calls make trial_envs a speed: the setting is the padding, and a grid at 8 or 2 trials at once is the same.
    padded = [Grid(dataclasses.replace(TINY, trial_envs=n, trial_inference_batch=8), "unused") for n in (8, 2)]
    fmt = [g.settings(next(c for c in g.cells() if c.name.endswith("trials/fmt_seed0"))) for g in padded]
    assert fmt[0] == fmt[1]
    assert fmt[0]["trial_inference_batch"] == 8
    assert "trial_envs" not in fmt[0]
    with pytest.raises(ValueError, match="invalid grid sizes"):
        dataclasses.replace(TINY, trial_envs=8, trial_inference_batch=4)


def test_a_paced_demonstrator_records_that_tasks_demonstrations_and_runs_its_expert_trials():
    two = dataclasses.replace(TINY, tasks=("gear_assembly", "battery_disassembly"))
    spec = dataclasses.replace(two, demo_approach_scales=(("battery_disassembly", 0.4),))
    grid, plain = Grid(spec, "unused"), Grid(two, "other")
    settings = {c.name: grid.settings(c) for c in grid.cells()}
    assert settings["battery_disassembly/demos"]["approach_scale"] == 0.4
    assert settings["battery_disassembly/trials/expert"]["approach_scale"] == 0.4
    # The blind script and the policies are not the demonstrator; the gear's cells are the plain grid's.
    for name in ("battery_disassembly/trials/blind", "battery_disassembly/trials/fmt_seed0", "battery_disassembly/blind"):
        assert "approach_scale" not in settings[name], name
    assert all(settings[c.name] == plain.settings(c) for c in plain.cells() if c.task == "gear_assembly")
    assert spec.for_task("gear_assembly").demo_approach_scales == ()
    assert spec.for_task("battery_disassembly").demo_approach_scales == spec.demo_approach_scales
    assert GridSpec.from_dict(spec_dict(spec)) == spec
    for bad in ((("open_lid", 0.4),), (("battery_disassembly", 0.0),), (("battery_disassembly", 1.2),),
                (("battery_disassembly", 0.4), ("battery_disassembly", 0.5))):
        with pytest.raises(ValueError, match="demo_approach_scales"):
            dataclasses.replace(two, demo_approach_scales=bad)


def test_anchored_actions_train_the_heads_on_a_store_that_holds_the_commanded_tcp():
    two = dataclasses.replace(TINY, tasks=("gear_assembly", "open_lid"))
    spec = dataclasses.replace(two, anchored_tasks=("gear_assembly",))
    grid, plain = Grid(spec, "unused"), Grid(two, "other")
    settings = {c.name: grid.settings(c) for c in grid.cells()}
    head, encoder = "gear_assembly/train/fmt_seed0", "gear_assembly/encoder"
    assert settings[head]["actions"] == "anchored" and "actions" not in settings[encoder]
    assert settings["gear_assembly/demos"]["target_poses"] is True
    assert not {"actions", "target_poses"} & {k for c in plain.cells() for k in plain.settings(c)}
    assert all(settings[c.name] == plain.settings(c) for c in plain.cells() if c.task == "open_lid")
    assert spec.for_task("open_lid").anchored_tasks == ()
    assert spec.for_task("gear_assembly").anchored_tasks == ("gear_assembly",)
    assert GridSpec.from_dict(spec_dict(spec)) == spec
    with pytest.raises(ValueError, match="anchored_tasks"):
        dataclasses.replace(TINY, anchored_tasks=("open_lid",))
