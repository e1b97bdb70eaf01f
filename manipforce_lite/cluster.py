"""The experiment grid's cells run concurrently: on a Ray cluster, or in worker processes of this machine.

    manipforce-lite grid --profile full --executor ray --address auto --root /shared/runs/full
    manipforce-lite grid --profile full --workers 2

The driver (the process that calls :func:`run_on_ray` or :func:`run_in_processes`) plans exactly
what :meth:`Grid.run` would run (:meth:`Grid.plan`), hands each cell whose inputs are ready to the
pool with its resource request (:class:`CellResources`) and, as each finishes, writes its marker
and summary itself (:meth:`Grid.finish`): one writer for the manifest and the tables, in the
order the cells end.
A worker runs the cell's work (:meth:`Grid.run_cell`) on ``root``, which every node must see at
the same absolute path (a shared filesystem); it never writes a marker, so a worker lost midway
leaves its cell to run again, as an interrupted local run does. Blind and trials cells that are
done but missing under ``root`` are restored from their summary by the driver.

A cell's outputs do not depend on where it ran, up to the floating-point differences between
machines and thread counts (:mod:`manipforce_lite.provenance` records both): a cell asks for
as many CPUs as it runs torch threads, so a worker with the local run's thread count gives the
local run's bits.

Without Ray, :func:`run_in_processes` runs the same plan on a machine's own cores: a cell starts
once what it needs is done and its CPUs are free, so two trials cells (one CPU each: MuJoCo's
physics runs on one thread) share a 2-core machine where :meth:`Grid.run` would run them one
after the other, and a training (two CPUs) runs alone.

Ray is an optional dependency (the ``cluster`` extra: ``pip install -e ".[cluster]"``).
"""

from __future__ import annotations

import copy
import multiprocessing
import time
from collections.abc import Callable, Collection
from concurrent import futures
from dataclasses import dataclass

from .cells import KINDS, Cell
from .grid import Grid

__all__ = ["CellResources", "run_on_ray", "run_in_processes"]


@dataclass(frozen=True)
class CellResources:
    """What a cell of each kind asks Ray for: CPUs (and as many torch threads), and the share of a
    GPU that its trainings (``gpus_per_training``) and a policy's trials (``gpus_per_trials``) take
    when the grid's device is a GPU."""

    demos: int = KINDS["demos"].cpus
    blind: int = KINDS["blind"].cpus
    encoder: int = KINDS["encoder"].cpus
    train: int = KINDS["train"].cpus
    trials: int = KINDS["trials"].cpus
    gpus_per_training: float = 1.0
    gpus_per_trials: float = 0.25

    def __post_init__(self) -> None:
        for kind in KINDS:
            if getattr(self, kind, 1) < 1:
                raise ValueError(f"CellResources.{kind}: a cell needs at least 1 CPU, not {getattr(self, kind)}")
        if not 0 < self.gpus_per_training <= 1 or not 0 < self.gpus_per_trials <= 1:
            raise ValueError(f"GPU shares must lie in (0, 1]: {self}")

    def request(self, cell: Cell, on_gpu: bool) -> dict:
        """Ray's ``options`` for ``cell``: ``num_cpus``, and ``num_gpus`` where it runs on a GPU."""
        # A kind without a field here asks for its class's CPUs (CellKind.cpus).
        options = {"num_cpus": getattr(self, cell.kind, KINDS[cell.kind].cpus)}
        if on_gpu and KINDS[cell.kind].uses_device(cell):
            options["num_gpus"] = self.gpus_per_trials if KINDS[cell.kind].reports else self.gpus_per_training
        return options


def _run_cell(grid: Grid, cell: Cell, threads: int) -> tuple[str, float, dict]:
    """A worker's part: the cell's work on ``threads`` torch threads (Grid.run_cell's result)."""
    import torch

    torch.set_num_threads(threads)
    return grid.run_cell(cell)


def _on_gpu(device: str, ray) -> bool:
    """Whether the grid's ``device`` puts its trainings on a GPU of the cluster's workers (``auto``:
    where the cluster has any; the driver's own machine may have none)."""
    if device == "auto":
        return ray.cluster_resources().get("GPU", 0) > 0
    return device != "cpu"


class _RayPool:
    """Cells as Ray tasks; Ray itself holds a cell back until its resources are free."""

    def __init__(self, ray, grid: Grid, resources: CellResources):
        self.ray, self.resources = ray, resources
        self.on_gpu = _on_gpu(grid.device, ray)
        self.task = ray.remote(_run_cell)

    def request(self, cell: Cell) -> dict:
        return self.resources.request(cell, self.on_gpu)

    def fits(self, options: dict, running: Collection[dict]) -> bool:
        return True

    def start(self, grid: Grid, cell: Cell, options: dict):
        return self.task.options(**options).remote(grid, cell, options["num_cpus"])

    def next_done(self, handles: Collection):
        (handle,), _ = self.ray.wait(list(handles), num_returns=1)
        return handle

    def result(self, handle) -> tuple[str, float, dict]:
        return self.ray.get(handle)


class _ProcessPool:
    """Cells in worker processes of this machine, as many at once as their CPUs fit in ``n_cpus``
    (a cell asking for more runs alone, on ``n_cpus`` threads)."""

    def __init__(self, n_cpus: int, resources: CellResources):
        # Spawned, not forked: a forked child would inherit torch's thread pool and MuJoCo's GL state.
        self.executor = futures.ProcessPoolExecutor(max_workers=n_cpus, mp_context=multiprocessing.get_context("spawn"))
        self.n_cpus, self.resources = n_cpus, resources

    def request(self, cell: Cell) -> dict:
        return {"num_cpus": min(self.resources.request(cell, False)["num_cpus"], self.n_cpus)}

    def fits(self, options: dict, running: Collection[dict]) -> bool:
        return not running or sum(o["num_cpus"] for o in running) + options["num_cpus"] <= self.n_cpus

    def start(self, grid: Grid, cell: Cell, options: dict):
        return self.executor.submit(_run_cell, grid, cell, options["num_cpus"])

    def next_done(self, handles: Collection):
        done, _ = futures.wait(list(handles), return_when=futures.FIRST_COMPLETED)
        return next(iter(done))

    def result(self, handle) -> tuple[str, float, dict]:
        return handle.result()


def run_on_ray(grid: Grid, only: str | Collection[str] | None = None, log: Callable[[str], None] = print, *,
               address: str | None = None, resources: CellResources = CellResources(),
               init_options: dict | None = None) -> list[Cell]:
    """Run the grid's pending cells (:meth:`Grid.pending`) as Ray tasks; returns those that ran, in
    the order they finished. ``address``: the cluster's (``auto``: the one this node belongs to;
    None: a local cluster started here, on this machine's cores, unless Ray is already
    initialized); ``init_options``: more arguments of ``ray.init`` (e.g. ``num_cpus``).

    When a cell fails, no further cell starts; the running ones finish and are recorded, then
    the first error is raised (as :meth:`Grid.run` raises it), so a rerun continues from there."""
    import ray

    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, include_dashboard=False, **(init_options or {}))
    try:
        return _schedule(grid, only, log, _RayPool(ray, grid, resources))
    finally:
        if started_here:
            ray.shutdown()


def run_in_processes(grid: Grid, only: str | Collection[str] | None = None, log: Callable[[str], None] = print, *,
                     n_cpus: int = 2, resources: CellResources = CellResources(),
                     budget_s: float | None = None) -> list[Cell]:
    """Run the grid's pending cells in worker processes of this machine, as many at once as their
    CPUs (:class:`CellResources`) fit in ``n_cpus``, each on as many torch threads; returns those
    that ran, in the order they finished. ``budget_s``: no cell starts whose estimate would end past
    it (as :meth:`Grid.run`'s; the first always starts). Failures as :func:`run_on_ray`'s."""
    if n_cpus < 1:
        raise ValueError(f"n_cpus must be at least 1, got {n_cpus}")
    pool = _ProcessPool(n_cpus, resources)
    try:
        return _schedule(grid, only, log, pool, budget_s)
    finally:
        pool.executor.shutdown(wait=True, cancel_futures=True)


def _queued(cell: Cell, options: dict) -> str:
    gpus = f", {options['num_gpus']} GPU" if "num_gpus" in options else ""
    return f"{cell.name}: queued ({options['num_cpus']} CPU{gpus})"


def _schedule(grid: Grid, only, log, pool, budget_s: float | None = None) -> list[Cell]:
    grid.verify()
    todo = grid.plan(only)
    if any(KINDS[cell.kind].reports and fresh for cell, fresh in todo):
        grid.check_protocol()
    # What a worker holds: the grid on the absolute root, without the results folder it never writes.
    remote_grid = copy.copy(grid)
    remote_grid.root, remote_grid.results_dir = grid.root.resolve(), None
    waiting = {cell.name: (cell, fresh) for cell, fresh in todo}
    planned, finished, running, ran = set(waiting), set(), {}, []
    error: BaseException | None = None
    budget_spent = False  # then no further cell starts either; a rerun continues
    started_run = time.perf_counter()
    while waiting or running:
        progressed = False
        rates = grid.seconds_per_unit() if budget_s is not None else None  # once a round: it reads every marker
        for name, (cell, fresh) in list(waiting.items()):
            if error is not None or budget_spent or not all(need not in planned or need in finished
                                                              for need in cell.needs):
                continue
            options, restores = pool.request(cell), grid.restores(cell, fresh)
            if not restores and not pool.fits(options, [o for _, _, _, o in running.values()]):
                continue
            if not restores and budget_s is not None and (ran or running) and \
                    time.perf_counter() - started_run + grid.estimate_s(cell, rates) > budget_s:
                log(f"{cell.name}: not started, it would pass the budget of {budget_s / 3600:.1f} h; run again to continue")
                budget_spent = True
                continue
            del waiting[name]
            progressed = True
            settings = grid.settings(cell)  # now that what it needs has its stamps
            if restores:
                grid.restore(cell)
                log(f"{cell.name}: restored from the summary")
                finished.add(name)
                ran.append(cell)
                continue
            running[pool.start(remote_grid, cell, options)] = (cell, fresh, settings, options)
            log(_queued(cell, options))
        if not running:
            if progressed and waiting and error is None and not budget_spent:  # a restored cell may free others
                continue
            if waiting and error is None and not budget_spent:
                raise RuntimeError(f"cells wait on cells that never run: {sorted(waiting)}")
            break
        handle = pool.next_done(running)
        cell, fresh, settings, _ = running.pop(handle)
        try:
            detail, seconds, where = pool.result(handle)
        except Exception as failure:  # noqa: BLE001 (a worker's error, re-raised once the others are recorded)
            log(f"{cell.name}: failed ({type(failure).__name__}); no further cell starts")
            error = error or failure
            continue
        note = grid.finish(cell, fresh, settings, detail, seconds, where)
        finished.add(cell.name)
        ran.append(cell)
        log(f"{cell.name}: done in {seconds:.0f} s: {detail}" + (f"; {note}" if note else ""))
    if error is not None:
        raise error
    return ran
