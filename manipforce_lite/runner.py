"""Run the kit's notebooks with papermill: as tests (``smoke``) and as the reproduction (``quick``)."""

from __future__ import annotations

import time
from pathlib import Path

from .config import PROFILES, repo_root, runs_dir

__all__ = ["notebook_paths", "run_notebook", "run_all"]


def notebook_paths(notebooks_dir: str | Path | None = None) -> list[Path]:
    """The numbered notebooks (``NN_name.ipynb``), in chapter order."""
    folder = Path(notebooks_dir) if notebooks_dir is not None else repo_root() / "notebooks"
    return sorted(p for p in folder.glob("[0-9][0-9]_*.ipynb"))


def run_notebook(path: str | Path, profile: str, output_dir: str | Path | None = None, *,
                 seed: int | None = None, timeout_s: int | None = None) -> Path:
    """Execute one notebook top to bottom with ``profile`` (and ``seed``) injected as parameters.

    The executed copy goes to ``output_dir`` (default runs/<profile>/), where the notebook also
    writes its figures and results. On a failing cell, papermill raises PapermillExecutionError
    naming the cell and its traceback; the partly executed copy is still written.
    """
    import papermill  # imported here: it is slow to import and only runs need it

    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; choose one of {sorted(PROFILES)}")
    path = Path(path).resolve()
    out_dir = Path(output_dir) if output_dir is not None else runs_dir(profile)
    out_dir.mkdir(parents=True, exist_ok=True)
    parameters = {"profile": profile, "output_dir": str(out_dir)}
    if seed is not None:
        parameters["seed"] = int(seed)
    output = out_dir / path.name
    papermill.execute_notebook(str(path), str(output), parameters=parameters, cwd=str(path.parent),
                               progress_bar=False, execution_timeout=timeout_s, kernel_name="python3")
    return output


def run_all(profile: str, output_dir: str | Path | None = None, *, seed: int | None = None,
            only: str | None = None) -> list[tuple[Path, float]]:
    """Run every notebook in order (or those whose name contains ``only``); (output, seconds) each."""
    results = []
    for path in notebook_paths():
        if only and only not in path.name:
            continue
        start = time.perf_counter()
        output = run_notebook(path, profile, output_dir, seed=seed)
        results.append((output, time.perf_counter() - start))
        print(f"{path.name}: {results[-1][1]:.1f} s -> {output}", flush=True)
    if not results:
        raise ValueError(f"no notebook matches {only!r}")
    return results
