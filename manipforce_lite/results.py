"""A grid's results folder (``data/results/<profile>/``) and the checks that make it tamper-evident.

The folder holds, per task, each finished cell's marker (``<task>/done/<cell>.json``) and its
summary files (the trials CSV, the blind script, training histories), and a ``manifest.json``
over all of them. Each marker stores the sha256 of its summary files and the manifest the
sha256 of each marker, so :func:`verify_results` finds a summary file edited, deleted or added,
a marker edited, deleted, added or unreadable, and a manifest written for another grid, and
names the file. (Someone who rewrites files, markers and manifest consistently is caught by
version control, not here: the folder is committed.)
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

__all__ = ["ResultsError", "SUMMARY_GLOBS", "digest", "read_marker", "verify_results"]

# Files under a task's folder that are summaries (each must belong to a marker).
SUMMARY_GLOBS = ("trials/*.csv", "blind.json", "blind_search.csv", "*/history.json")


class ResultsError(ValueError):
    """A results folder that does not hold together; the message names the file."""


def digest(payload: bytes) -> str:
    return hashlib.sha256(payload).hexdigest()


def read_marker(path: Path) -> dict:
    """A marker's JSON; ResultsError naming the file when it cannot be read."""
    try:
        marker = json.loads(path.read_text())
        if not isinstance(marker, dict) or "settings" not in marker:
            raise ValueError("not a cell marker")
        return marker
    except (OSError, UnicodeDecodeError, ValueError) as error:
        raise ResultsError(f"{path}: unreadable marker ({error}); restore it from version control, or delete "
                           f"it and its summary files to rerun the cell") from None


def verify_results(folder: str | Path, cells: dict[str, str], spec: dict) -> None:
    """Check a results folder against the grid it belongs to.

    Args:
        folder: the results folder.
        cells: marker path (relative to ``folder``) -> cell name, for every cell of the grid.
        spec: the grid's spec as JSON (:func:`manipforce_lite.protocol.spec_dict`).

    Raises ResultsError naming the file when: a marker is unreadable, belongs to no cell of the
    grid, records no file hashes, or its hash is not the manifest's; a summary file a marker names
    is missing or its sha256 differs; a summary file belongs to no marker; the manifest is
    missing (with markers there), lists a cell without its marker or misses one, or was written
    for another spec. A folder without markers or manifest (a grid that has not summarized any
    cell yet) passes.
    """
    folder = Path(folder)
    manifest_path = folder / "manifest.json"
    markers = {p.relative_to(folder).as_posix(): p for p in sorted(folder.glob("*/done/*.json"))}
    if not markers and not manifest_path.exists():
        return
    if not manifest_path.exists():
        raise ResultsError(f"{manifest_path}: missing, with {len(markers)} cell markers in {folder}")
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, ValueError) as error:
        raise ResultsError(f"{manifest_path}: unreadable manifest ({error})") from None
    written = _filled(manifest.get("spec"))
    if written != spec:
        fields = sorted(k for k in set(spec) | set(written or {}) if (written or {}).get(k) != spec.get(k))
        raise ResultsError(f"{manifest_path}: the manifest of another grid (its spec differs in {fields})")
    listed = manifest.get("cells", {})
    claimed: set[str] = set()
    for relative, path in markers.items():
        if relative not in cells:
            raise ResultsError(f"{path}: a marker of no cell of this grid")
        name = cells[relative]
        if name not in listed:
            raise ResultsError(f"{path}: a marker the manifest does not list ({manifest_path})")
        if listed[name].get("marker_sha256") != digest(path.read_bytes()):
            raise ResultsError(f"{path}: its sha256 is not the one {manifest_path} records (the marker was edited)")
        marker = read_marker(path)
        if "files" not in marker:
            raise ResultsError(f"{path}: records no sha256 of its summary files")
        for file, expected in marker["files"].items():
            summary = folder / file
            if not summary.exists():
                raise ResultsError(f"{summary}: missing (cell {name}'s marker {path} names it)")
            if digest(summary.read_bytes()) != expected:
                raise ResultsError(f"{summary}: its sha256 is not the one cell {name}'s marker records (edited)")
            claimed.add(file)
    marker_of = {name: relative for relative, name in cells.items()}
    for name in listed:
        if name not in marker_of or marker_of[name] not in markers:
            raise ResultsError(f"{folder / marker_of.get(name, name)}: missing (the manifest lists cell {name})")
    for task_dir in sorted(p for p in folder.iterdir() if p.is_dir()):
        for pattern in SUMMARY_GLOBS:
            for path in sorted(task_dir.glob(pattern)):
                if path.relative_to(folder).as_posix() not in claimed:
                    raise ResultsError(f"{path}: a summary file no cell's marker records")


def _filled(spec: dict | None) -> dict | None:
    """A manifest's spec with the fields added to GridSpec since it was written at their defaults
    (as a protocol reads its grid), or as it is if it is no grid's."""
    from .grid import GridSpec
    from .protocol import spec_dict

    try:
        return spec_dict(GridSpec.from_dict(spec))
    except (TypeError, ValueError):
        return spec
