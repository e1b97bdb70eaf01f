"""What a grid's cells cost: seconds per unit of work (a demonstration, a training window, a
trial) measured on the cells that have run, this grid's and then earlier grids', and each
cell's expected run time from them (what ``Grid.run(budget_s=...)`` and ``grid --status`` use).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from .cells import KINDS, Cell
from .records import read_marker

if TYPE_CHECKING:
    from .grid import Grid

__all__ = ["CostModel"]


def rate_keys(cell: Cell, unit: str) -> list[str]:
    """The rates a cell's work is measured under, most specific first (the kind's own, ``unit``, aside)."""
    group = KINDS[cell.kind].rate_group(cell)
    if group is None:
        return [f"{unit}/{cell.task}"]
    return [f"{unit}/{cell.task}/{group}", f"{unit}/{group}"]


def measured_rates(markers: Iterable[dict | None]) -> dict[str, float]:
    """Mean seconds per unit of work under every key of :func:`rate_keys` (and the plain unit) of
    the markers that recorded their work (each marker carries its ``cell``; None: not run)."""
    measured: dict[str, list[float]] = {}
    for marker in markers:
        if marker is not None and marker.get("work", {}).get("units"):
            rate, unit = marker["seconds"] / marker["work"]["units"], marker["work"]["unit"]
            for key in (unit, *rate_keys(marker["cell"], unit)):
                measured.setdefault(key, []).append(rate)
    return {key: sum(rates) / len(rates) for key, rates in measured.items()}


def prior_markers(folder: Path) -> Iterator[dict]:
    """An earlier grid's markers (under ``folder``), each with the cell it is of."""
    for path in sorted(folder.glob("*/done/*.json")):
        task, kind_method = path.parent.parent.name, path.stem
        kind, _, method = kind_method.partition("_")
        marker = read_marker(path, f"{task}/{kind}/{method}")
        yield {**marker, "cell": KINDS[kind].cell(task, method)}


class CostModel:
    """Run-time estimates of ``grid``'s cells, from its markers and its ``priors``' folders."""

    def __init__(self, grid: Grid):
        self.grid = grid

    def seconds_per_unit(self, own: bool = True) -> dict[str, float]:
        """Seconds per unit of work of the finished cells: per kind of work (``head_window``), per
        variant of a head or method of a trial (``head_window/fmt``, ``trial/policy``: an RGB-only
        head costs a fraction of FMT's) and per task as well (``head_window/open_lid/fmt``: a long
        F/T window costs more). The same of the ``prior`` grids' markers, under ``prior/``; a kind
        that has run nowhere takes its constant measured on the quick gear grid
        (``CellKind.prior_s``). ``own=False`` leaves this grid's cells out: the rates the grid was
        estimated by before any of them ran."""
        grid = self.grid
        measured = {} if not own else measured_rates(
            {**marker, "cell": cell} if (marker := grid.marker(cell.name)) else None for cell in grid.cells())
        prior: dict[str, float] = {}
        for folder in grid.priors:  # the first prior that measured a rate gives it
            for key, rate in measured_rates(prior_markers(folder)).items():
                prior.setdefault(f"prior/{key}", rate)
        constants = {kind.unit: prior.get(f"prior/{kind.unit}", kind.prior_s) for kind in KINDS.values()}
        return {**constants, **prior, **measured}

    def estimate_s(self, cell: Cell, rates: dict[str, float] | None = None) -> float:
        """A cell's expected run time (s): its work times the most specific rate of
        :meth:`seconds_per_unit` (``rates``) there is: per task and variant, then per variant or
        method, then per kind of work, at each level this grid's before the prior's."""
        kind = KINDS[cell.kind]
        units, unit = kind.work(self.grid.spec, cell), kind.unit
        rates = rates or self.seconds_per_unit()
        for key in rate_keys(cell, unit):
            for found in (key, f"prior/{key}"):
                if found in rates:
                    return units * rates[found]
        return units * rates[unit]

    def prior_check(self) -> dict[str, tuple[float, float]]:
        """How the estimate made before this grid ran (:meth:`seconds_per_unit` with ``own=False``)
        compares with what its finished cells recorded: ``{kind: (estimated_s, recorded_s)}`` over
        the finished cells of each kind, and under ``"grid"`` the whole grid's estimate then beside
        the recorded seconds of its finished cells plus the current estimate of the rest."""
        rates, now = self.seconds_per_unit(own=False), self.seconds_per_unit()
        check: dict[str, tuple[float, float]] = {}
        whole_then = whole_now = 0.0
        for cell in self.grid.cells():
            then = self.estimate_s(cell, rates)
            whole_then += then
            if not self.grid.is_done(cell):
                whole_now += self.estimate_s(cell, now)
                continue
            marker = self.grid.marker(cell.name)
            estimated, recorded = check.get(cell.kind, (0.0, 0.0))
            check[cell.kind] = (estimated + then, recorded + marker["seconds"])
            whole_now += marker["seconds"]
        return {**check, "grid": (whole_then, whole_now)}
