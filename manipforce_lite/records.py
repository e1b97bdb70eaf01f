"""Where a grid's cells are recorded: one marker per cell under the grid's root, and, with a
results folder, each finished cell's summary (its small files and its marker, with their
sha256) and the folder's ``manifest.json``.

A marker (``<task>/done/<kind>[_<method>].json``) holds the cell's ``settings``, its run time in
``seconds``, its ``stamp`` (changed each time its result is made afresh), its ``work``, its
``result`` line and its ``provenance``. The summary's copy counts over the root's: it is what
was measured (:meth:`CellRecords.marker`).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

from .files import write_bytes_atomic, write_json_atomic
from .results import digest

__all__ = ["CellRecords", "marker_name"]


def marker_name(cell_name: str) -> str:
    """The marker file of the cell called ``cell_name`` (``task/kind[/method]``), under its task."""
    task, *rest = cell_name.split("/")
    return f"{task}/done/{'_'.join(rest)}.json"


def read_marker(path: Path, cell_name: str) -> dict | None:
    """The marker at ``path`` (None if there is none); ValueError naming the file if it is unreadable."""
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path}: unreadable marker of cell {cell_name} ({error}); delete it to rerun the cell") from None


class CellRecords:
    """The markers under ``root`` and the summaries in ``results_dir`` (None: no summaries)."""

    def __init__(self, root: Path, results_dir: Path | None):
        self.root, self.results_dir = root, results_dir

    def local(self, cell_name: str) -> dict | None:
        return read_marker(self.root / marker_name(cell_name), cell_name)

    def summary(self, cell_name: str) -> dict | None:
        return None if self.results_dir is None else \
            read_marker(self.results_dir / marker_name(cell_name), cell_name)

    def marker(self, cell_name: str) -> dict | None:
        """The marker that counts: the summary's where there is one, else the root's; None: not run."""
        return self.summary(cell_name) or self.local(cell_name)

    def write_local(self, cell_name: str, marker: dict) -> None:
        write_json_atomic(self.root / marker_name(cell_name), marker)

    def summarize(self, cell_name: str, files: Iterable[str], marker: dict) -> bool:
        """Copy ``files`` (paths under ``root``) and the marker, with the files' sha256, to
        ``results_dir``, the marker last: a summary counts only once its files are there. False
        (nothing written) without a results folder."""
        if self.results_dir is None:
            return False
        digests = {}
        for name in files:
            payload = (self.root / name).read_bytes()
            if name.endswith("history.json"):  # one value per step: compact, a third of the indented size
                payload = json.dumps(json.loads(payload), separators=(",", ":")).encode()
            write_bytes_atomic(self.results_dir / name, payload)
            digests[name] = digest(payload)
        write_json_atomic(self.results_dir / marker_name(cell_name), {**marker, "files": digests})
        return True

    def restore(self, cell_name: str, files: Iterable[str]) -> None:
        """Copy a summarized cell's ``files`` and marker back under ``root``."""
        for name in files:
            write_bytes_atomic(self.root / name, (self.results_dir / name).read_bytes())
        self.write_local(cell_name, self.summary(cell_name))

    def differs_from_summary(self, files: Iterable[str]) -> list[str]:
        """Those of ``files`` (paths under ``root``, written by a cell rebuilt from its summary's
        settings and seeds) whose content is not the summary's: what was measured on the cell was
        measured on other outputs. A history is compared without its wall-clock ``seconds``; a file
        missing on either side differs."""
        differs = []
        for name in files:
            here, there = self.root / name, self.results_dir / name
            if not (here.exists() and there.exists()) or _comparable(here) != _comparable(there):
                differs.append(name)
        return differs

    def drop(self, cell_name: str, files: Iterable[str]) -> None:
        """Delete a cell's markers (root and summary) and its summary ``files``."""
        (self.root / marker_name(cell_name)).unlink(missing_ok=True)
        if self.results_dir is not None:
            for name in files:
                (self.results_dir / name).unlink(missing_ok=True)
            (self.results_dir / marker_name(cell_name)).unlink(missing_ok=True)

    def write_manifest(self, cell_names: Iterable[str], header: dict, spec: dict) -> None:
        """``results_dir/manifest.json``: ``header`` (what the grid says of itself: commit, machine,
        seeds), ``commits`` (commit -> how many summarized cells ran at it), the grid's ``spec`` and
        each summarized cell's run time, result, commit and marker sha256."""
        cells, commits = {}, {}
        for name in cell_names:
            path = self.results_dir / marker_name(name)
            if path.exists():
                marker = self.summary(name)
                commit = marker.get("provenance", {}).get("commit") or "unrecorded"
                commits[commit] = commits.get(commit, 0) + 1
                cells[name] = {"seconds": round(marker["seconds"], 1), "result": marker["result"],
                               "commit": commit, "marker_sha256": digest(path.read_bytes())}
        write_json_atomic(self.results_dir / "manifest.json", {**header, "commits": commits, "spec": spec,
                                                               "cells": cells})


def _comparable(path: Path) -> object:
    """A summary file's content as two runs of the same cell should agree on it."""
    if path.name == "history.json":
        history = json.loads(path.read_text())
        history.pop("seconds", None)  # wall time differs from run to run
        return history
    return path.read_bytes()
