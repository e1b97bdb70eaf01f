"""Shipped trainings: one task's trained grid cells, packed so that a class takes them instead of
training them (the ``class`` profile, ``data/packs/class/``).

A pack is a small grid root: the markers of the task's ``demos``, ``encoder`` and ``train`` cells
as they ran (settings, stamp, provenance), each trained cell's loss history and policy, and
``pack.json``: the command that trained the cells and the commits they ran at, the sha256 of
every file, and the digest of the demonstrations the policies were trained on. The weights are stored at half precision (each
weight rounded to 11 significant bits: a course's policies, half the size); the small normalizing
buffers stay at full precision.

The demonstrations are not shipped (50 MB): a class records them itself (chapter 03), and
:func:`install_pack` takes the pack's cells only where that recording's :func:`demos_digest` is
the pack's, so the policies it installs are the ones these very demonstrations trained. Then the
cells are the grid's own (:meth:`~manipforce_lite.grid.Grid.adopt`): their settings, the stamps of
the cells they need included, must equal this grid's, on this checkout's code.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .config import data_dir
from .files import write_json_atomic
from .provenance import git_state, sha256_file
from .records import CellRecords, marker_name

__all__ = ["PackError", "Installed", "pack_dir", "shipped_pack", "demos_digest", "write_pack", "read_pack",
           "install_pack", "PACKED_KINDS"]

PACKED_KINDS = ("encoder", "train")  # what a pack ships trained (the demos cell: its marker alone)
POLICY_FILES = ("config.json", "normalizer.json", "model.safetensors")
SCHEMA_VERSION = 1


class PackError(ValueError):
    """A pack that cannot be written or read: a cell not trained, a file damaged or missing."""


class Installed(NamedTuple):
    """What :func:`install_pack` did: the cells taken (in plan order), a line saying so and why,
    and whether cells the pack holds will train here instead (its data or code differ)."""

    taken: list[str]
    line: str
    trains_here: bool = False


def pack_dir(profile_name: str) -> Path:
    """Where the kit ships the pack of the profile called ``profile_name``: ``data/packs/<name>/``."""
    return data_dir() / "packs" / profile_name


def shipped_pack(profile_name: str) -> Path | None:
    """The pack the kit ships for the profile called ``profile_name`` (:func:`pack_dir`), or None."""
    pack = pack_dir(profile_name)
    return pack if (pack / "pack.json").exists() else None


def demos_digest(store) -> str:
    """A sha256 (hex) of a recording store's content: every episode's metadata and every stream's
    timestamps and samples (decoded, so equal recordings agree whatever compressor wrote them)."""
    digest = hashlib.sha256()
    for k in range(len(store)):
        digest.update(json.dumps(store.meta(k), sort_keys=True, default=str).encode())
        for name in sorted(store.stream_names(k)):
            stream = store.stream(k, name)
            for array in (stream.time_s, stream.data):
                array = np.ascontiguousarray(array)
                digest.update(f"{name}:{array.dtype.str}:{array.shape}".encode())
                digest.update(array.tobytes())
    return digest.hexdigest()


def _cells(grid, task: str) -> list:
    """The cells of ``task`` a pack holds: its demos cell, then its trained ones, in plan order."""
    return [c for c in grid.cells() if c.task == task and (c.kind == "demos" or c.kind in PACKED_KINDS)]


def _folder(cell) -> str:
    """A trained cell's folder under its task (``encoder`` or the method's)."""
    return "encoder" if cell.kind == "encoder" else cell.method


def _half_weights(policy_dir: Path, out_dir: Path) -> None:
    """The policy at ``policy_dir`` into ``out_dir``: its parameters at half precision, its buffers
    as they were, and the config's weights sha256 the new file's."""
    import torch
    from safetensors.torch import save_file

    from .model import load_policy

    policy = load_policy(policy_dir)
    parameters = {name for name, _ in policy.named_parameters()}
    state = {name: (t.to(torch.float16) if name in parameters and t.is_floating_point() else t).contiguous()
             for name, t in policy.state_dict().items()}
    out_dir.mkdir(parents=True, exist_ok=True)
    save_file(state, str(out_dir / "model.safetensors"))
    config = json.loads((policy_dir / "config.json").read_text())
    config["weights_sha256"] = sha256_file(out_dir / "model.safetensors")
    write_json_atomic(out_dir / "config.json", config)
    shutil.copyfile(policy_dir / "normalizer.json", out_dir / "normalizer.json")


def write_pack(grid, task: str, out_dir: str | Path, command: str) -> Path:
    """Pack ``task``'s trained cells of ``grid`` (its demos, encoder and train cells, each done
    under the grid's root) into ``out_dir``, replacing what is there only once the new pack is
    whole. ``command``: how the cells were made, for ``pack.json``. Returns ``out_dir``."""
    out_dir = Path(out_dir)
    cells = _cells(grid, task)
    if not cells:
        raise PackError(f"the grid has no cells of task {task!r}")
    for cell in cells:
        if not grid.is_local(cell):
            raise PackError(f"{grid.root / marker_name(cell.name)}: cell {cell.name} is not done under {grid.root} "
                            f"with this grid's settings; run it first (manipforce-lite grid --only {cell.name})")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        records = CellRecords(staging, None)
        for cell in cells:
            records.write_local(cell.name, grid.records.local(cell.name))
            if cell.kind in PACKED_KINDS:
                source = grid.task_dir(task) / _folder(cell)
                target = staging / task / _folder(cell)
                _half_weights(source / "policy", target / "policy")
                shutil.copyfile(source / "history.json", target / "history.json")
        files = sorted(p.relative_to(staging).as_posix() for p in staging.rglob("*") if p.is_file())
        write_json_atomic(staging / "pack.json", {
            "schema": SCHEMA_VERSION, "task": task, "cells": [c.name for c in cells], "command": command,
            "trained_at": sorted({grid.records.local(c.name)["provenance"]["commit"] for c in cells}),
            "packed_at": git_state()["commit"], "weights": "float16 parameters, float32 buffers",
            "demos_sha256": demos_digest(grid.store(task)),
            "files": {name: sha256_file(staging / name) for name in files}})
        if out_dir.exists():
            shutil.rmtree(out_dir)
        staging.rename(out_dir)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return out_dir


def read_pack(pack_root: str | Path) -> dict:
    """``pack.json`` of the pack at ``pack_root``, every file it lists checked against its sha256:
    PackError naming the file that is missing or changed."""
    pack_root = Path(pack_root)
    path = pack_root / "pack.json"
    try:
        pack = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise PackError(f"{path}: not a pack's description ({type(error).__name__}: {error})") from None
    if pack.get("schema") != SCHEMA_VERSION:
        raise PackError(f"{path}: pack schema {pack.get('schema')!r}, this kit reads {SCHEMA_VERSION}")
    for name, expected in pack["files"].items():
        file = pack_root / name
        if not file.is_file():
            raise PackError(f"{file}: listed in {path} but missing")
        if sha256_file(file) != expected:
            raise PackError(f"{file}: sha256 {sha256_file(file)[:16]}... is not the {expected[:16]}... that {path} "
                            f"lists: changed or damaged after it was packed")
    return pack


def install_pack(grid, pack_root: str | Path) -> Installed:
    """Take the pack's trained cells into ``grid`` where they are this grid's own. Nothing is taken
    before the pack's task's demonstrations are recorded under the grid's root with the pack's settings, nor when their
    :func:`demos_digest` is not the pack's (the policies were trained on other data), nor for a
    cell whose settings or code differ from this grid's (:meth:`~manipforce_lite.grid.Grid.adopt`).
    Then the demos cell takes the pack's marker (the same recording, its stamp the one the trained
    cells name). PackError if a file of the pack is damaged."""
    pack_root = Path(pack_root)
    pack = read_pack(pack_root)
    task = pack["task"]
    if task not in grid.spec.tasks:
        return Installed([], f"{pack_root}: a pack of {task}, not of this grid's tasks")
    shipped = CellRecords(pack_root, None)
    wanted = [c for c in _cells(grid, task) if c.kind in PACKED_KINDS and c.name in pack["cells"]]
    if wanted and all(grid.is_done(c) for c in wanted):
        return Installed([], f"{pack_root}: its {len(wanted)} trained cells are done here already")
    demos = next(c for c in grid.cells() if c.task == task and c.kind == "demos")
    theirs, ours = shipped.local(demos.name), grid.records.local(demos.name)
    if ours is None or not grid.is_local(demos):
        return Installed([], f"{pack_root}: waits for {demos.name} to be recorded here (chapter 03)")
    if ours["settings"] != theirs["settings"]:
        return Installed([], f"{pack_root}: its demonstrations' settings are not this grid's; the cells train "
                                 f"here", trains_here=True)
    if ours["stamp"] != theirs["stamp"]:
        found = demos_digest(grid.store(task))
        if found != pack["demos_sha256"]:
            return Installed([], f"{pack_root}: the demonstrations recorded here (digest {found[:12]}) are not "
                                 f"those its policies were trained on ({pack['demos_sha256'][:12]}): other code or "
                                 f"libraries recorded them; the cells train here", trains_here=True)
        grid.take_marker(demos, theirs)
    taken = grid.adopt(pack_root, kinds=PACKED_KINDS, same_code=True)
    left = [c.name for c in wanted if not grid.is_done(c)]
    line = (f"{pack_root}: took {len(taken)} trained cells (trained by `{pack['command']}` at "
            f"{', '.join(c[:10] for c in pack['trained_at'])})")
    if left:
        line += f"; {len(left)} differ from this checkout's and train here: {', '.join(left)}"
    return Installed(taken, line, trains_here=bool(left))

