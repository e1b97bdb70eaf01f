"""Run the kit's notebooks with papermill: as tests (``smoke``) and as the reproduction (``quick``)."""

from __future__ import annotations

import ast
import json
import re
import time
from pathlib import Path

from .config import MAIN_TASK, PROFILES, data_dir, get_profile, repo_root, runs_dir

__all__ = ["notebook_paths", "chapter_table", "run_notebook", "run_all", "notebook_grid", "training_store",
           "task_model", "profile_model", "grid_tables", "results_table"]

FIRST_TASK_CHAPTER = "03_"  # chapters from here on take a ``task`` parameter; 01-02 calibrate the rig


def notebook_paths(notebooks_dir: str | Path | None = None) -> list[Path]:
    """The numbered notebooks (``NN_name.ipynb``), in chapter order."""
    folder = Path(notebooks_dir) if notebooks_dir is not None else repo_root() / "notebooks"
    return sorted(p for p in folder.glob("[0-9][0-9]_*.ipynb"))


def chapter_table(results_dir: str | Path, notebooks_dir: str | Path | None = None):
    """The course map (pandas DataFrame, a row per chapter after the index): its title, how many
    learning goals its first cell lists, how many exercises its reference answers hold
    (``notebooks/solutions/chNN.py``, a function each), its last run time from its results JSON
    in ``results_dir`` (``last run [s]``: None where it has not run) and its opening paragraph."""
    import pandas as pd

    from .book import notebook_summary, notebook_title

    rows = []
    for path in notebook_paths(notebooks_dir):
        if path.name.startswith("00_"):
            continue
        first = "".join(json.loads(path.read_text())["cells"][0]["source"])
        goals = first.split("**Learning goals**", 1)[-1]
        answers = path.parent / "solutions" / f"ch{path.name[:2]}.py"
        exercises = sum(isinstance(node, ast.FunctionDef) for node in ast.parse(answers.read_text()).body) \
            if answers.exists() else 0
        results = Path(results_dir) / f"{path.stem}.json"
        rows.append({"chapter": notebook_title(path), "learning goals": len(re.findall(r"^\d+\. ", goals, flags=re.M)),
                     "exercises": exercises,
                     "last run [s]": json.loads(results.read_text()).get("runtime_s") if results.exists() else None,
                     "opens with": notebook_summary(path)})
    return pd.DataFrame(rows)


def run_notebook(path: str | Path, profile: str, output_dir: str | Path | None = None, *,
                 seed: int | None = None, task: str | None = None, timeout_s: int | None = None,
                 progress: bool = False, parameters: dict | None = None) -> Path:
    """Execute one notebook top to bottom with ``profile`` (and ``seed``, ``task``) injected as
    parameters; ``task`` only for the chapters that take one (03 on). ``progress``: papermill's
    bar over the notebook's cells; ``parameters``: more of the parameters cell's names (e.g.
    ``{"solutions": True}``: the exercises take their reference answers).

    The executed copy goes to ``output_dir`` (default ``runs_dir(profile, task)``), where the
    notebook also writes its figures and results. On a failing cell, papermill raises PapermillExecutionError
    naming the cell and its traceback; the partly executed copy is still written.
    """
    import papermill  # imported here: it is slow to import and only runs need it

    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; choose one of {sorted(PROFILES)}")
    path = Path(path).resolve()
    takes_task = path.name >= FIRST_TASK_CHAPTER
    if task is not None and not takes_task:
        raise ValueError(f"{path.name} takes no task (only chapters from {FIRST_TASK_CHAPTER} on)")
    out_dir = Path(output_dir) if output_dir is not None else runs_dir(profile, task or MAIN_TASK)
    out_dir.mkdir(parents=True, exist_ok=True)
    parameters = {**(parameters or {}), "profile": profile, "output_dir": str(out_dir)}
    if seed is not None:
        parameters["seed"] = int(seed)
    if task is not None:
        parameters["task"] = task
    output = out_dir / path.name
    papermill.execute_notebook(str(path), str(output), parameters=parameters, cwd=str(path.parent),
                               progress_bar=progress, execution_timeout=timeout_s, kernel_name="python3")
    return output


def run_all(profile: str, output_dir: str | Path | None = None, *, seed: int | None = None,
            only: str | None = None, task: str | None = None, progress: bool = False) -> list[tuple[Path, float]]:
    """Run every notebook in order (or those whose name contains ``only``) on the profile's
    first task, then the chapters that take a task (03 on) on each of its other tasks
    (``Profile.tasks``); (output, seconds) each. With ``task``, those chapters on that task only;
    ``progress``: papermill's bar over each notebook's cells."""
    if task is not None:
        runs = [(task, True)]
    else:  # (the task passed to the notebooks, only the chapters that take one)
        _, *others = get_profile(profile).tasks  # the first, every chapter: the notebooks' default task
        runs = [(None, False)] + [(name, True) for name in others]
    # The index last: its table then shows the run times of the chapters this run made.
    paths = sorted(notebook_paths(), key=lambda p: p.name.startswith("00_"))
    results = []
    for run_task, task_chapters_only in runs:
        for path in paths:
            if (only and only not in path.name) or (task_chapters_only and path.name < FIRST_TASK_CHAPTER):
                continue
            start = time.perf_counter()
            output = run_notebook(path, profile, output_dir, seed=seed, task=run_task, progress=progress)
            results.append((output, time.perf_counter() - start))
            print(f"{path.name}{f' ({run_task})' if run_task else ''}: {results[-1][1]:.1f} s -> {output}", flush=True)
    if not results:
        raise ValueError(f"no notebook matches {only!r}")
    return results


def notebook_grid(profile, output_dir: str | Path | None = None, task: str = MAIN_TASK):
    """The experiment grid's cells of ``task`` (:class:`~manipforce_lite.grid.Grid`), which
    chapters 03-08 run one part at a time: demonstrations (03), trainings (06, 07), trials (08).
    Under ``runs/<profile>/grid/``, where ``manipforce-lite grid`` runs the whole grid, so each
    reuses what the other did; under ``<output_dir>/grid/`` with ``output_dir``. Its report trials
    run under the profile's committed protocol (``data/results/<profile>/protocol.json``). Where the
    kit ships a pack of the profile's trainings (``data/packs/<profile>/``, the ``class`` profile's),
    its cells are taken once the demonstrations are recorded (:func:`~manipforce_lite.pack.install_pack`).
    Its cells run ``profile.workers`` at once, a training on ``profile.train_cpus`` of those cores."""
    from .cluster import CellResources
    from .grid import Grid, GridSpec
    from .pack import install_pack, shipped_pack

    root = (Path(output_dir) if output_dir is not None else runs_dir(profile)) / "grid"
    grid = Grid(GridSpec.from_profile(profile).for_task(task), root,
                protocol=data_dir() / "results" / profile.name / "protocol.json",
                workers=profile.workers, resources=CellResources(train=profile.train_cpus))
    if (pack := shipped_pack(profile.name)) is not None:
        installed = install_pack(grid, pack)
        if installed.taken or installed.trains_here:
            print(installed.line)
    return grid


def task_model(wrist_px: int, task: str | None = None) -> dict:
    """FMTConfig overrides for policies of the simulated ``task`` (a name; None: gear assembly's)
    on wrist images of ``wrist_px``: :func:`~manipforce_lite.variants.model_overrides` with the
    task's F/T window (``Task.ft_window_s``; None: the paper's)."""
    from .sim.tasks import get_task
    from .variants import model_overrides

    return model_overrides(wrist_px, get_task(task).ft_window_s if task is not None else None)


def profile_model(profile, task: str | None = None) -> dict:
    """:func:`task_model` for a profile's policies: the wrist images at the size they were
    recorded (``DemoSizes.wrist_px``)."""
    return task_model(profile.demos.wrist_px, task)


def training_store(profile, output_dir: str | Path | None = None, task: str = MAIN_TASK):
    """The processed store of ``task``'s demonstrations in the profile's grid
    (:func:`notebook_grid`); recorded and processed first (the grid's demos cell, as notebook
    03 runs it) when a later chapter runs alone."""
    from .recording import RecordingStore

    grid = notebook_grid(profile, output_dir, task)
    grid.run(only=[f"{task}/demos"])
    return RecordingStore.open(grid.stores(task)[1])


def grid_tables(profile, root: str | Path, shipped_dir: str | Path | None = None) -> tuple[dict, str]:
    """The whole grid's tables (:meth:`~manipforce_lite.grid.Grid.tables` over every task of the
    profile) and a line saying where they come from.

    The grid in ``root`` once it has Table I results for every task of the profile; until then the
    kit's shipped results (``shipped_dir``, default ``data/results/<profile>/``, written by
    ``manipforce-lite grid`` with their ``manifest.json``), labelled as not computed here; the
    partial grid of ``root`` where nothing is shipped."""
    from .grid import Grid, GridSpec

    spec = GridSpec.from_profile(profile)
    own = Grid(spec, root)
    tables = own.tables()
    shipped = Path(shipped_dir) if shipped_dir is not None else data_dir() / "results" / profile.name
    tasks_run = set(tables["table_i"]["task"]) if len(tables["table_i"]) else set()
    if tasks_run >= set(spec.tasks) or not (shipped / "manifest.json").exists():
        return tables, f"this machine's grid ({own.root})"
    manifest = json.loads((shipped / "manifest.json").read_text())
    source = (f"SHIPPED results ({shipped}, commit {str(manifest.get('commit'))[:10]}, "
              f"{manifest['machine']['cpu_count']} CPUs): not computed here")
    return Grid(spec, shipped, results_dir=shipped).tables(), source


def results_table(out_dir: str | Path) -> str:
    """The evaluation's results (notebook 08's JSON in ``out_dir``) as a text table: Table I with
    its baselines and the paired McNemar p-value of FMT against each, the ablations and F/T rates,
    the force diagnostics; '' if notebook 08 has not run."""
    path = Path(out_dir) / "08_mujoco_evaluation.json"
    if not path.exists():
        return ""
    results = json.loads(path.read_text())
    paper = results["paper_table_1"]
    lines = [f"{results.get('task', 'gear_assembly')}, profile {results['profile']}, seed {results['seed']}, report seeds "
             f"{results['report_seeds'][0]}-{results['report_seeds'][1]}",
             f"{'':34s} {'success':>8s} {'95 % CI':>11s} {'trials':>6s} {'lenient':>7s} {'mean F [N]':>10s} "
             f"{'p vs FMT':>8s} {'paper':>6s}"]

    def row(label: str, s: dict, p_value: float | None = None, paper_rate: float | None = None) -> str:
        lenient = "" if s.get("lenient_rate") is None else f"{s['lenient_rate']:.2f}"
        return (f"{label:34s} {s['success_rate']:8.2f} {s['ci95_low']:5.2f}-{s['ci95_high']:4.2f} {s['trials']:6d} "
                f"{lenient:>7s} {s['mean_force_n']:10.2f} {'' if p_value is None else f'{p_value:.4f}':>8s} "
                f"{'' if paper_rate is None else f'{paper_rate:.2f}':>6s}")

    contrasts = results.get("table_1_contrasts", {})
    papers = {"FMT": paper.get("fmt"), "RGB-only": paper.get("rgb_only")}
    for label, s in results["table_1"].items():
        p_value = contrasts.get(label, {}).get("p_value")
        lines.append(row(f"Table I: {label}", s, p_value, papers.get(label)))
    ablation_p = results.get("ablation_contrasts", {})
    lines += [row(f"ablation: {k}", v, ablation_p.get(k, {}).get("p_value")) for k, v in results["ablations"].items()]
    diagnostic_p = results.get("diagnostic_contrasts", {})
    lines += [row(f"FMT, F/T {k}", v, diagnostic_p.get(k, {}).get("p_value")) for k, v in results["diagnostics"].items()]
    return "\n".join(lines)
