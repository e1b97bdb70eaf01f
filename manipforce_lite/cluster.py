"""The experiment grid on a Ray cluster: every cell a Ray task, started once the cells it needs are done.

    manipforce-lite grid --profile full --executor ray --address auto --root /shared/runs/full

The driver (the process that calls :func:`run_on_ray`) plans exactly what :meth:`Grid.run`
would run (:meth:`Grid.plan`), hands each cell whose inputs are ready to Ray with its resource
request (:class:`CellResources`) and, as each finishes, writes its marker and summary itself
(:meth:`Grid.finish`): one writer for the manifest and the tables, in the order the cells end.
A worker runs the cell's work (:meth:`Grid.run_cell`) on ``root``, which every node must see at
the same absolute path (a shared filesystem); it never writes a marker, so a worker lost midway
leaves its cell to run again, as an interrupted local run does. Blind and trials cells that are
done but missing under ``root`` are restored from their summary by the driver.

A cell's outputs do not depend on where it ran, up to the floating-point differences between
machines and thread counts (:mod:`manipforce_lite.provenance` records both): a cell asks for
as many CPUs as it runs torch threads, so a worker with the local run's thread count gives the
local run's bits.

Ray is an optional dependency (the ``cluster`` extra: ``pip install -e ".[cluster]"``).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Collection
from dataclasses import dataclass

from .cells import KINDS, Cell
from .grid import Grid

__all__ = ["CellResources", "run_on_ray"]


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
        return _schedule(grid, only, log, resources, ray)
    finally:
        if started_here:
            ray.shutdown()


def _schedule(grid: Grid, only, log, resources: CellResources, ray) -> list[Cell]:
    grid.verify()
    todo = grid.plan(only)
    if any(KINDS[cell.kind].reports and fresh for cell, fresh in todo):
        grid.check_protocol()
    # What a worker holds: the grid on the absolute root, without the results folder it never writes.
    remote_grid = copy.copy(grid)
    remote_grid.root, remote_grid.results_dir = grid.root.resolve(), None
    on_gpu = _on_gpu(grid.device, ray)
    task = ray.remote(_run_cell)
    waiting = {cell.name: (cell, fresh) for cell, fresh in todo}
    planned, finished, running, ran = set(waiting), set(), {}, []
    error: BaseException | None = None
    while waiting or running:
        progressed = False
        for name, (cell, fresh) in list(waiting.items()):
            if error is not None or not all(need not in planned or need in finished for need in cell.needs):
                continue
            del waiting[name]
            progressed = True
            settings = grid.settings(cell)  # now that what it needs has its stamps
            if grid.restores(cell, fresh):
                grid.restore(cell)
                log(f"{cell.name}: restored from the summary")
                finished.add(name)
                ran.append(cell)
                continue
            options = resources.request(cell, on_gpu)
            running[task.options(**options).remote(remote_grid, cell, options["num_cpus"])] = (cell, fresh, settings)
            log(f"{cell.name}: queued ({options['num_cpus']} CPU" + (f", {options['num_gpus']} GPU" if
                                                                       "num_gpus" in options else "") + ")")
        if not running:
            if progressed and waiting and error is None:  # a cell restored above may have freed others
                continue
            if waiting and error is None:
                raise RuntimeError(f"cells wait on cells that never run: {sorted(waiting)}")
            break
        (ref,), _ = ray.wait(list(running), num_returns=1)
        cell, fresh, settings = running.pop(ref)
        try:
            detail, seconds, where = ray.get(ref)
        except Exception as failure:  # noqa: BLE001 (a worker's error, re-raised once the others are recorded)
            log(f"{cell.name}: failed ({type(failure).__name__}); no further cell starts")
            error = error or failure
            continue
        grid.finish(cell, fresh, settings, detail, seconds, where)
        finished.add(cell.name)
        ran.append(cell)
        log(f"{cell.name}: done in {seconds:.0f} s: {detail}")
    if error is not None:
        raise error
    return ran
