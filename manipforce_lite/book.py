"""A browsable copy of the executed notebooks: static HTML pages with their figures, and an index.

``make book`` (after ``make reproduce``) renders ``runs/<profile>/*.ipynb`` (and the chapters
run on other tasks, ``runs/<profile>/<task>/*.ipynb``) into ``runs/<profile>/book/``: one
self-contained page per notebook (figures embedded as data URIs, so the folder opens offline
and can be published as it is) and ``index.html`` linking them in chapter order with each
chapter's title.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

from .files import write_bytes_atomic

__all__ = ["build_book", "notebook_title"]


def notebook_title(path: str | Path) -> str:
    """The first heading of a notebook's first markdown cell (its file name without one)."""
    cells = json.loads(Path(path).read_text()).get("cells", [])
    for cell in cells:
        if cell.get("cell_type") == "markdown":
            for line in "".join(cell.get("source", [])).splitlines():
                if line.startswith("#"):
                    return line.lstrip("#").strip()
            break
    return Path(path).stem


def build_book(runs: str | Path, out_dir: str | Path | None = None) -> Path:
    """Render the executed notebooks under ``runs`` (a profile's ``runs/<profile>/``: its own
    and its task folders') as HTML into ``out_dir`` (default ``runs/book/``); returns the
    index page. ValueError if there is no executed notebook to render."""
    from nbconvert import HTMLExporter

    runs = Path(runs)
    out = Path(out_dir) if out_dir is not None else runs / "book"
    notebooks = sorted(runs.glob("[0-9][0-9]_*.ipynb")) + sorted(
        p for p in runs.glob("*/[0-9][0-9]_*.ipynb") if p.parent.name not in ("book", "grid"))
    if not notebooks:
        raise ValueError(f"{runs}: no executed notebooks (NN_*.ipynb) to render; run `make reproduce` first")
    exporter = HTMLExporter(template_name="lab")
    entries = []
    for path in notebooks:
        body, _ = exporter.from_filename(str(path))
        name = path.stem if path.parent == runs else f"{path.parent.name}__{path.stem}"
        write_bytes_atomic(out / f"{name}.html", body.encode())
        task = "" if path.parent == runs else f" ({path.parent.name.replace('_', ' ')})"
        entries.append(f'<li><a href="{html.escape(name)}.html">{html.escape(notebook_title(path) + task)}</a></li>')
    index = ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>manipforce-lite</title></head><body>\n"
             f"<h1>manipforce-lite: the executed notebooks ({html.escape(runs.name)})</h1>\n<ol>\n"
             + "\n".join(entries) + "\n</ol>\n</body></html>\n")
    return write_bytes_atomic(out / "index.html", index.encode())
