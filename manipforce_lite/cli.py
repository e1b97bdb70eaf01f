"""``manipforce-lite`` command line: run the notebooks (``reproduce``) without opening Jupyter,
record demonstrations (``collect``), process them into a training store (``process``), train a
policy (``train``), search a task's blind scripts
(``search-blind``), evaluate a policy, a blind script or the expert in simulation
(``evaluate``), export a store as a LeRobot dataset (``export-lerobot``) or in the official
release's layout (``export-official``), import a store of the official release (``import``),
run the paper's experiments (``grid``), compare executors on development seeds (``study``),
render the executed notebooks as HTML (``book``), print the device's marker sheets (``markers``)."""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import os
import shlex
import sys
import tempfile
from pathlib import Path

from .config import DEVELOPMENT_SEEDS, MAIN_TASK, PROFILES, get_profile, hardware_dir, repo_root, runs_dir
from .files import write_bytes_atomic, write_json_atomic
from .hardware import FT_NATIVE_RATE_HZ
from .protocol import Protocol, ProtocolError
from .results import ResultsError
from .sim.tasks import TASKS
from .variants import ACTION_SOURCES, VARIANTS


# Argument types: a bad value is refused before any work starts, with the argument's name.
def _at_least(minimum, kind=int):
    def parse(text: str):
        value = kind(text)
        if not value >= minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {text}")
        return value
    return parse


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:  # NaN too
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


def _fraction(text: str) -> float:
    value = float(text)
    if not 0 <= value < 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1), got {text}")
    return value


def _device(text: str) -> str:
    """A torch device this machine has (train.resolve_device: cpu, cuda, cuda:<n>, auto)."""
    from .train import resolve_device

    try:
        return resolve_device(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _writable_file(text: str) -> str:
    """A file path whose folder exists or can be made, and can be written: checked before a
    run whose results would otherwise be lost at the end."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a folder, not a file")
    folder = path.absolute().parent
    while not folder.exists():
        folder = folder.parent
    if not folder.is_dir() or not os.access(folder, os.W_OK):
        raise argparse.ArgumentTypeError(f"cannot write {text}: {folder} is not a writable folder")
    try:  # a file there, for real: permission bits do not stop root, a read-only filesystem does
        tempfile.TemporaryFile(dir=folder).close()
    except OSError as error:
        raise argparse.ArgumentTypeError(f"cannot write {text}: {folder}: {error.strerror}") from None
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="manipforce-lite", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    for add in (_add_reproduce, _add_book, _add_markers, _add_collect, _add_process, _add_train,
                _add_export_lerobot, _add_export_official, _add_import, _add_evaluate, _add_search_blind,
                _add_grid, _add_study, _add_pack):
        add(commands)
    args = parser.parse_args(argv)

    try:
        args.run(args)
    except (ResultsError, ProtocolError) as error:  # a message naming the file, without a traceback
        print(f"manipforce-lite {args.command}: {error}", file=sys.stderr)
        return 2
    return 0


def _add_reproduce(commands) -> None:
    reproduce = commands.add_parser("reproduce", help="run every notebook in order with papermill")
    reproduce.add_argument("--profile", default="quick", choices=sorted(PROFILES))
    reproduce.add_argument("--seed", type=int, default=None, help="override the profile's seed")
    reproduce.add_argument("--only", default=None, help="run only notebooks whose name contains this")
    reproduce.add_argument("--task", default=None, help="run chapters 03-08 on this task only, into "
                                                        "runs/<profile>/<task>/ (default: the profile's tasks: every "
                                                        "chapter on gear assembly, and in `full` 03-08 on the others)")
    reproduce.add_argument("--output-dir", default=None, help="default: runs/<profile>/")
    reproduce.set_defaults(run=_reproduce)


def _add_book(commands) -> None:
    book = commands.add_parser("book", help="render the notebooks `reproduce` executed into static HTML with an index")
    book.add_argument("--profile", default="quick", choices=sorted(PROFILES))
    book.add_argument("--out", default=None, help="default: runs/<profile>/book/")
    book.set_defaults(run=_book)


def _book(args) -> None:
    from .book import build_book

    print(build_book(runs_dir(args.profile), args.out))


def _add_markers(commands) -> None:
    markers = commands.add_parser("markers", help="write printable marker and ChArUco sheets (PDF + PNG)")
    markers.add_argument("--out", default=None, help="default: hardware/print/")
    markers.add_argument("--dpi", type=_at_least(72), default=300)
    markers.set_defaults(run=_markers)


def _add_collect(commands) -> None:
    collect = commands.add_parser("collect", help="record simulated demonstrations into a zarr store")
    collect.add_argument("--task", default="gear_assembly", choices=sorted(TASKS))
    collect.add_argument("--episodes", type=_at_least(1), required=True)
    collect.add_argument("--out", required=True, help="store path (created or appended to)")
    collect.add_argument("--first-seed", type=_at_least(0), default=0)
    collect.add_argument("--tracker", choices=["truth", "rendered"], default="truth",
                         help="tracker from ground truth + noise (fast) or from rendered 1280x720 frames")
    collect.add_argument("--wrist-px", type=_at_least(16), default=64)
    collect.set_defaults(run=_collect)


def _add_process(commands) -> None:
    pr = commands.add_parser("process", help="process a raw store's successful demonstrations into a training store "
                                             "(gravity-compensated F/T, actions, tool identified from its calibration)")
    pr.add_argument("--raw", required=True, help="raw store (collect's OUT)")
    pr.add_argument("--out", required=True, help="training store path (created or appended to)")
    pr.set_defaults(run=_process)


def _add_train(commands) -> None:
    tr = commands.add_parser("train", help="train FMT (or an ablation) on a training store; resumable")
    tr.add_argument("--data", required=True, help="training store (processing.process_store's output)")
    tr.add_argument("--out", required=True, help="run folder: last.pt, history.json, policy/")
    tr.add_argument("--preset", choices=["lite", "paper"], default="lite")
    tr.add_argument("--variant", choices=sorted(VARIANTS), default="fmt")
    tr.add_argument("--actions", choices=sorted(ACTION_SOURCES), default="commanded",
                    help="deltas of the commanded target (default), of the tracked TCP (the paper's), or the "
                         "commanded target anchored on the tracked TCP at each chunk's start")
    tr.add_argument("--image-px", type=_at_least(16), default=None,
                    help="model input size (default: the store's wrist images; one token per 16 px)")
    tr.add_argument("--ft-window-s", type=_positive_float, default=None,
                    help="the F/T window's span W in seconds (default: the observed frames' span, 1/30 s, the "
                         "paper's); longer shows the F/T history before the frames too")
    tr.add_argument("--ft-decimate", action="store_true",
                    help="below 200 Hz, take the latest native F/T sample per slot (plain decimation) instead of "
                         "the mean over the slot (the default, anti-aliased)")
    tr.add_argument("--image-encoder-from", default=None,
                    help="a policy folder (e.g. the task's RGB-only policy) whose image encoder is kept frozen; "
                         "its features of the store are computed once and only the rest trains (much faster)")
    tr.add_argument("--dropout", type=_fraction, default=None, help="the transformers' dropout (default: the preset's)")
    tr.add_argument("--decoder-layers", type=_at_least(1), default=None,
                    help="layers of the diffusion head's decoder (default: the preset's); with cached image features, "
                         "--dropout 0 --decoder-layers 2 trains about 3x faster than end to end")
    tr.add_argument("--steps", type=_at_least(1), required=True)
    tr.add_argument("--batch", type=_at_least(1), default=64)
    tr.add_argument("--lr", type=_positive_float, default=1e-4)
    tr.add_argument("--warmup", type=_at_least(0), default=500, help="warm-up steps")
    tr.add_argument("--checkpoint-every", type=_at_least(1), default=100,
                    help="steps between checkpoints (last.pt; the one before is kept as previous.pt)")
    tr.add_argument("--val-every", type=_at_least(1), default=100, help="steps between validations")
    tr.add_argument("--val-fraction", type=_fraction, default=0.1)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--device", type=_device, default="cpu", help="cpu, cuda, cuda:<n> or auto (a GPU where there is one)")
    tr.set_defaults(run=_train)


def _add_export_lerobot(commands) -> None:
    ex = commands.add_parser("export-lerobot", help="write a training store as a LeRobot v3.0 dataset (parquet + mp4), "
                                                    "each frame with its F/T window (needs the 'lerobot' extra)")
    ex.add_argument("store", help="training store (process's OUT)")
    ex.add_argument("out", help="dataset folder (must not exist)")
    ex.add_argument("--ft-rate-hz", type=_positive_float, default=FT_NATIVE_RATE_HZ)
    ex.add_argument("--ft-window-s", type=_positive_float, default=None,
                    help="the F/T window's span (default: the observed frames', 1/30 s)")
    ex.add_argument("--task-text", default=None, help="the task's description (default: from its name)")
    ex.add_argument("--keyframe-every", type=_at_least(1), default=None,
                    help="frames between the videos' keyframes (default: 1, every frame, so a random read decodes "
                         "one; LeRobot's own encoding uses 2)")
    ex.set_defaults(run=_export_lerobot)


def _add_export_official(commands) -> None:
    ex = commands.add_parser("export-official", help="write a training store in the official ManipForce release's "
                                                     "zarr layout, which its training code reads ('import' reads "
                                                     "it back)")
    ex.add_argument("store", help="training store (process's OUT)")
    ex.add_argument("out", help="zarr store to create (must not exist)")
    ex.add_argument("--actions", choices=["tracked", "commanded"], default="tracked",
                    help="the steps written as actions: the tracked TCP's (what the release records) or the "
                         "demonstrator's commanded target's (the kit's training default)")
    _add_gripper_widths(ex, "the store's widest", "the store's narrowest")
    ex.set_defaults(run=_export_official)


def _add_gripper_widths(command, open_default: str, closed_default: str) -> None:
    """The openings (m) the release's gripper states 1 (open) and 0 (closed) stand for; None: the defaults named."""
    command.add_argument("--gripper-open-m", type=_positive_float, default=None,
                         help=f"the opening gripper state 1 (open) stands for, m (default: {open_default})")
    command.add_argument("--gripper-closed-m", type=_at_least(0.0, float), default=None,
                         help=f"the opening gripper state 0 (closed) stands for, m (default: {closed_default})")


def _add_import(commands) -> None:
    im = commands.add_parser("import", help="convert a store of the official ManipForce release (its converter's "
                                            "data/ and meta/ groups) into a kit training store; every check passes "
                                            "before anything is written")
    im.add_argument("release", help="the release's zarr store")
    im.add_argument("out", help="training store to create (must not exist)")
    _add_gripper_widths(im, "what the store records, as an export of the kit's does, else 0.08",
                        "what the store records, else 0")
    im.set_defaults(run=_import)


def _import(args) -> None:
    from .importers import import_official_store

    store = import_official_store(args.release, args.out, gripper_open_m=args.gripper_open_m,
                                  gripper_closed_m=args.gripper_closed_m)
    print(f"{args.out}: {len(store)} episodes of {args.release}")


def _add_evaluate(commands) -> None:
    ev = commands.add_parser("evaluate", help="run a trained policy, a blind script or the expert in simulation; "
                                              "writes a CSV of trials")
    who = ev.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy", help="a policy folder (train's OUT/policy)")
    who.add_argument("--blind", help="a blind script's parameters (search-blind's OUT)")
    who.add_argument("--expert", action="store_true", help="the task's scripted demonstrator (privileged)")
    ev.add_argument("--task", default="gear_assembly", choices=sorted(TASKS))
    ev.add_argument("--trials", type=_at_least(1), default=20)
    ev.add_argument("--tool-from", required=True, help="training store whose episodes carry the identified tool")
    ev.add_argument("--out", required=True, type=_writable_file, help="CSV path")
    ev.add_argument("--max-duration", type=_positive_float, default=15.0, help="seconds per trial")
    ev.add_argument("--seeds", choices=["development", "report"], default="development",
                    help="development seeds while tuning; report seeds only for a final table, under --protocol")
    ev.add_argument("--device", type=_device, default="cpu", help="where the policy's inference runs: cpu, cuda, "
                                                                  "cuda:<n> or auto (a GPU where there is one)")
    ev.add_argument("--protocol", default=None, help="with --seeds report: the committed protocol.json whose report "
                                                     "seeds to run on (the first --trials of them)")
    ev.set_defaults(run=_evaluate)


def _add_search_blind(commands) -> None:
    sb = commands.add_parser("search-blind", help="search a task's open-loop scripts on development seeds; writes "
                                                  "the best script (JSON) and the search table (CSV beside it)")
    sb.add_argument("--task", default="gear_assembly", choices=sorted(TASKS))
    sb.add_argument("--out", required=True, type=_writable_file, help="JSON path of the best script")
    sb.add_argument("--tool-from", required=True, help="training store whose episodes carry the identified tool")
    sb.add_argument("--points", type=_at_least(1), default=128)
    sb.add_argument("--first-seeds", type=_at_least(1), default=4)
    sb.add_argument("--keep", type=_at_least(1), default=16)
    sb.add_argument("--seeds", type=_at_least(1), default=16, help="development seeds the kept points rerun on")
    sb.add_argument("--max-duration", type=_positive_float, default=15.0, help="seconds per trial")
    sb.add_argument("--workers", type=_at_least(1), default=2)
    sb.add_argument("--prefixes", default="", help="comma-separated smaller searches measured inside this one "
                                                  "(e.g. 128,256,512 of 1024 points): prints how the best found grew")
    sb.set_defaults(run=_search_blind)


def _add_grid(commands) -> None:
    gr = commands.add_parser("grid", help="the paper's experiments (Table I, Fig. 7, Fig. 8) as one resumable grid "
                                          "of cells: demonstrations, blind search, trainings, trials; rerun to continue")
    gr.add_argument("--profile", default=None, choices=sorted(PROFILES),
                    help="default: the spec of --results' protocol.json where --results is given, else quick")
    gr.add_argument("--root", default=None, help="default: runs/<profile>/grid/ (where `reproduce` runs it too)")
    gr.add_argument("--results", default=None, help="where each finished cell's summary goes, and where cells count "
                                                    "as done from (default: data/results/<profile>/; 'none': nowhere)")
    gr.add_argument("--hours", type=_positive_float, default=None, help="start no cell that would end past this many hours; "
                                                             "run again to continue")
    gr.add_argument("--only", default=None, help="run only the cells whose name contains this (and what they need), "
                                                 "e.g. 'gear_assembly/' or 'trials'")
    gr.add_argument("--status", action="store_true", help="list the cells, done or not, and the time left; run nothing")
    gr.add_argument("--tables", action="store_true", help="print Table I, Fig. 7 and Fig. 8 as markdown, the paper's "
                                                         "numbers beside them (as in tables.md), and the commits the "
                                                         "cells ran at, after verifying the results; run nothing")
    gr.add_argument("--summarize", action="store_true",
                    help="write into the results folder the summaries of the cells done under --root that it lacks "
                         "(the chapters' run of the profile's grid, say), then the tables; run nothing")
    gr.add_argument("--notes", action="store_true", help="print, per task, the facts docs/results.md's 'Reading the "
                                                        "tables' rests on (per-seed counts, damage, release times), "
                                                        "after verifying the results; run nothing")
    gr.add_argument("--executor", choices=["local", "ray"], default="local",
                    help="local: one cell after another in this process; ray: every cell a Ray task on the cluster "
                         "at --address, as soon as the cells it needs are done (needs the 'cluster' extra; --root on "
                         "a filesystem every node shares)")
    gr.add_argument("--workers", type=_at_least(1), default=1,
                    help="with --executor local: run cells in worker processes of this machine, as many at once as "
                         "their CPUs fit in this many cores (two trials cells on 2; default 1: one after another in "
                         "this process)")
    gr.add_argument("--train-cpus", type=_at_least(1), default=None,
                    help="the cores a training takes among --workers (default 2: alone on 2 cores; 1 with "
                         "--workers 2: two heads side by side, 1.35 times the heads an hour on gear), and on Ray "
                         "the CPUs it asks for")
    gr.add_argument("--address", default=None, help="with --executor ray: the cluster's address ('auto': the one "
                                                    "this node belongs to; default: a local cluster on this machine)")
    gr.add_argument("--device", default="cpu", help="where trainings and policies' trials run: cpu, cuda, cuda:<n> "
                                                    "or auto (a GPU where there is one)")
    gr.add_argument("--prior", default=None, help="an earlier grid's results folder whose cells' run times estimate "
                                                  "this one's until it has its own (default: the profile's archive "
                                                  "in data/results/retired/, where there is one; 'none': constants)")
    gr.add_argument("--adopt", action="append", default=[], metavar="ROOT",
                    help="first take the finished demonstrations, blind searches, encoders and trained policies "
                         "of the grid under ROOT (a study's: runs/study/full_<recipe>) wherever this grid's cells "
                         "have the same settings and ran on this checkout's code; repeatable")
    gr.add_argument("--register", action="store_true", help="write the profile's protocol.json into the results "
                                                           "folder (commit it before the report trials run); run nothing")
    gr.set_defaults(run=_grid)


def _add_pack(commands) -> None:
    pk = commands.add_parser("pack", help="pack one task's trained grid cells (demonstrations' marker, encoder, "
                                          "heads at half precision) so a class takes them instead of training "
                                          "(manipforce_lite.pack; the class profile's: data/packs/class/)")
    pk.add_argument("--profile", default="class", choices=sorted(PROFILES))
    pk.add_argument("--task", default=MAIN_TASK)
    pk.add_argument("--root", default=None, help="the grid whose cells are packed (default: runs/<profile>/grid/)")
    pk.add_argument("--out", default=None, help="default: data/packs/<profile>/")
    pk.add_argument("--made-by", default=None, help="the command that trained the cells, for pack.json (default: "
                                                    "manipforce-lite grid --profile <profile> --only <task>/train)")
    pk.set_defaults(run=_pack)


def _pack(args) -> None:
    from .grid import Grid, GridSpec
    from .pack import pack_dir, write_pack

    grid = Grid(GridSpec.from_profile(get_profile(args.profile)), args.root or runs_dir(args.profile) / "grid")
    made_by = args.made_by or f"manipforce-lite grid --profile {args.profile} --only {args.task}/train"
    out = write_pack(grid, args.task, args.out or pack_dir(args.profile), made_by)
    size_mb = sum(f.stat().st_size for f in out.rglob("*") if f.is_file()) / 1e6
    print(f"{out}: {args.task}'s trained cells, {size_mb:.1f} MB")


def _add_study(commands) -> None:
    st = commands.add_parser("study", help="run a grid's trained policies under several executors on development "
                                           "seeds (resumable) and print one table: successes, time per trial, "
                                           "McNemar against the first executor")
    st.add_argument("--profile", default="full", choices=sorted(PROFILES), help="the grid whose policies run")
    st.add_argument("--recipe", default="current", help="the profile's grid with one lever of manipforce_lite.study."
                                                        "RECIPES (its demonstrations and encoders shared with the "
                                                        "current recipe's where they are the same); with --table, "
                                                        "comma-separated recipes to compare")
    st.add_argument("--root", default=None, help="the grid's folder (default: runs/study/<profile>[_<recipe>]/)")
    st.add_argument("--out", default=None, help="where the trials go (default: the root's name + _executors)")
    st.add_argument("--tasks", default=None, help="comma-separated (default: the profile's)")
    st.add_argument("--methods", default="fmt_seed0,rgb_only_seed0", help="comma-separated trained policies, and "
                                                                          "blind for the grid's blind script")
    st.add_argument("--executors", default=",".join(("replan_8", "replan_4", "replan_2", "replan_1", "ensemble",
                                                     "official", "vote")),
                    help="comma-separated: replan_<k>, ensemble, official, vote, vote_<k>; the first is the baseline")
    st.add_argument("--seeds", type=_at_least(1), default=40, help="development seeds from 52000")
    st.add_argument("--envs", type=_at_least(1), default=8, help="trials run at once, their inference batched")
    st.add_argument("--inference-batch", type=_at_least(1), default=None,
                    help="pad every policy call to this many rows (at least --envs), so a trial's result does not "
                         "depend on the trials beside it (default: unpadded)")
    st.add_argument("--train", action="store_true", help="train the policies the grid lacks first (its train cells), "
                                                        "task by task")
    st.add_argument("--table", action="store_true", help="print the table of what has run; run nothing")
    st.add_argument("--markdown", action="store_true", help="print the table as markdown, a row per task and executor")
    st.set_defaults(run=_study)


def _archive(profile: str) -> Path | None:
    """The profile's latest archived grid (``data/results/retired/<profile>_*/``), whose cells' run
    times estimate a grid's (None if there is none)."""
    archives = sorted((repo_root() / "data" / "results" / "retired").glob(f"{profile}_*/*/done"))
    return archives[-1].parent.parent if archives else None


def _study(args) -> None:
    from .grid import Grid, GridSpec
    from .study import (executor_options, executor_table, fork_grid, markdown_study, recipe_spec, recipe_table,
                        run_executor_study)

    def show(table, empty: str) -> None:
        if args.tasks and len(table):
            table = table[table["task"].isin(args.tasks.split(","))]
        if not len(table):
            print(empty)
        else:
            print(markdown_study(table, args.methods.split(",")) if args.markdown else
                  table.to_string(index=False, float_format=lambda v: f"{v:.3g}") + "\n", end="")

    base = GridSpec.from_profile(get_profile(args.profile))
    recipes = args.recipe.split(",")
    names = args.executors.split(",")

    def folders(recipe: str, own: bool = True) -> tuple[Path, Path]:
        name = args.profile if recipe == "current" else f"{args.profile}_{recipe}"
        root = Path(args.root) if args.root and own else repo_root() / "runs" / "study" / name
        return root, Path(args.out) if args.out and own else root.with_name(root.name + "_executors")

    if args.table and len(recipes) > 1:
        show(recipe_table({r: folders(r)[1] for r in recipes}, executor=names[0], baseline=recipes[0]), "nothing has run")
        return
    root, out = folders(recipes[0])
    if not args.table:
        spec = recipe_spec(base, recipes[0])
        current = Grid(base, root if recipes[0] == "current" else folders("current", own=False)[0],
                       prior=_archive(args.profile))
        grid = current if recipes[0] == "current" else fork_grid(current, spec, root)
        tasks = args.tasks.split(",") if args.tasks else list(spec.tasks)
        methods = args.methods.split(",")
        for task in tasks:  # task by task, so each task's table fills while the next one trains
            if args.train:
                grid.run(only=[f"{task}/blind" if method == "blind" else f"{task}/train/{method}" for method in methods])
            run_executor_study(grid, [task], methods, lambda t: executor_options(t, spec.max_duration_s, names),
                               DEVELOPMENT_SEEDS.seeds(args.seeds, offset=2000), out, n_envs=args.envs,
                               inference_batch=args.inference_batch, progress=True)
    show(executor_table(out, baseline=names[0]), f"{out}: nothing has run")


def _reproduce(args) -> None:
    from .runner import results_table, run_all

    results = run_all(args.profile, args.output_dir, seed=args.seed, only=args.only, task=args.task, progress=True)
    total = sum(seconds for _, seconds in results)
    out = args.output_dir or runs_dir(args.profile, args.task or MAIN_TASK)
    print(f"\n{len(results)} notebook(s) in {total:.0f} s; executed notebooks, figures and "
          f"results are in {out}")
    table = results_table(out)
    if table:
        print("\n" + table)


def _collect(args) -> None:
    from .sim.collect import RecorderSpec, collect_demonstrations

    store = collect_demonstrations(args.task, args.episodes, args.out, first_seed=args.first_seed,
                                   recorder=RecorderSpec(wrist_px=args.wrist_px, tracker=args.tracker))
    demos = [store.meta(i) for i in range(len(store)) if store.meta(i).get("kind") == "demonstration"]
    print(f"{store.path}: {len(demos)} demonstrations ({sum(d['success'] for d in demos)} successful), "
          f"{store.nbytes_stored() / 1e6:.1f} MB")


def _process(args) -> None:
    from .hardware import load_hardware
    from .processing import process_store
    from .recording import RecordingStore

    store = process_store(RecordingStore.open(args.raw), args.out, load_hardware())
    print(f"{store.path}: {len(store)} training episodes")


def _export_lerobot(args) -> None:
    from .export import KEYFRAME_EVERY, export_lerobot

    out = export_lerobot(args.store, args.out, ft_rate_hz=args.ft_rate_hz, ft_window_s=args.ft_window_s,
                         task_text=args.task_text, keyframe_every=args.keyframe_every or KEYFRAME_EVERY)
    print(f"{out}: LeRobot v3.0 dataset of {args.store}")


def _export_official(args) -> None:
    from .export_official import export_official_store
    from .recording import RecordingStore

    store = RecordingStore.open(args.store)
    out = export_official_store(store, args.out, actions=args.actions, gripper_open_m=args.gripper_open_m,
                                gripper_closed_m=args.gripper_closed_m)
    print(f"{out}: {len(store)} episode(s) of {args.store} in the official release's layout")


def _markers(args) -> None:
    from .markers import write_print_sheets

    for path in write_print_sheets(args.out or hardware_dir() / "print", dpi=args.dpi):
        print(path)
    print("print at 100 % (no fit-to-page) and check the 50 mm bar")


def _train(args) -> None:
    import numpy as np

    from .recording import RecordingStore
    from .train import TrainSpec
    from .variants import image_size_overrides, train_variant

    spec = TrainSpec(steps=args.steps, batch_size=args.batch, lr=args.lr, warmup_steps=args.warmup, seed=args.seed,
                     device=args.device, checkpoint_every=args.checkpoint_every, val_every=args.val_every)
    store = RecordingStore.open(args.data)
    px = args.image_px or int(store.stream(0, "cam_wide").data.shape[1])
    head = {name: value for name, value in (("dropout", args.dropout), ("decoder_layers", args.decoder_layers))
            if value is not None}
    if args.ft_decimate:
        head["ft_antialias"] = False
    _, history = train_variant(store, args.variant, args.out, spec, preset=args.preset, actions=args.actions,
                               val_fraction=args.val_fraction, ft_window_s=args.ft_window_s,
                               image_encoder_from=args.image_encoder_from,
                               **head, **image_size_overrides(px, args.preset))
    print(f"{args.out}: {len(history['loss'])} steps, loss {np.mean(history['loss'][-50:]):.4f} (last 50), "
          f"validation {history['val_loss'][-1] if history['val_loss'] else float('nan'):.4f}, "
          f"{history['seconds']:.0f} s")


def _grid(args) -> None:
    grid, results = _grid_of(args)
    if args.executor == "local":  # a cluster's workers may have the GPU that this machine lacks
        from .train import resolve_device

        try:
            resolve_device(args.device)
        except ValueError as error:
            raise SystemExit(str(error)) from None
    for root in args.adopt:
        grid.verify()
        taken = grid.adopt(root)
        print(f"{root}: {len(taken)} cells taken" + (f" ({', '.join(taken)})" if taken else ""))
    _install_pack(grid, args)
    if args.register:
        _register(grid.spec, results)
    elif args.notes:
        from .report import reading_notes

        grid.verify()
        print(reading_notes(grid), end="")
    elif args.tables:
        _print_tables(grid, results)
    elif args.status:
        from .costs import CostModel

        grid.verify()
        status = grid.status()
        rates = grid.seconds_per_unit()
        for cell, done in status:
            print(f"{'done' if done else '    '}  {cell.name}")
        # A done cell is planned again (not fresh) where a cell still to run reads outputs this
        # root lacks (a fresh machine): blind scripts and trials are copied back, the rest rebuilt.
        plan = [(cell, fresh) for cell, fresh in grid.plan(args.only) if not grid.restores(cell, fresh)]
        cost_s = [(grid.estimate_s(cell, rates), fresh) for cell, fresh in plan]
        by_task: dict[str, list[bool]] = {}
        for cell, done in status:
            by_task.setdefault(cell.task, []).append(done)
        print("by task: " + ", ".join(f"{task} {sum(done)}/{len(done)}" for task, done in by_task.items()))
        rebuilt = [seconds for seconds, fresh in cost_s if not fresh]
        print(f"{sum(done for _, done in status)} of {len(status)} cells done; about "
              f"{sum(seconds for seconds, _ in cost_s) / 3600:.1f} h of work left"
              + (f", of which {sum(rebuilt) / 3600:.1f} h rebuild {len(rebuilt)} done cells' demonstrations or "
                 f"policies that cells still to run read and this root lacks" if rebuilt else ""))
        check = CostModel(grid).prior_check()
        then, now = check.pop("grid")
        print(f"the whole grid: {then / 3600:.1f} h at the prior's rates alone (its estimate before any cell ran), "
              f"{now / 3600:.1f} h now (what its finished cells recorded, and the rest's estimate)")
        if check:
            print("its finished cells, estimated then / recorded: " + "; ".join(
                f"{kind} {estimated:.0f} s / {recorded:.0f} s" for kind, (estimated, recorded) in check.items()))
    else:
        _run_grid(grid, args)


def _install_pack(grid, args) -> None:
    """Before a run, the trainings the kit ships for this profile (``data/packs/<profile>/``): its
    task's demonstrations recorded first, so the pack's cells can be checked against them."""
    from .pack import install_pack, shipped_pack

    pack = shipped_pack(args.profile) if args.profile else None
    if pack is None or args.register or args.notes or args.tables or args.status or args.summarize \
            or args.executor != "local":
        return
    task = json.loads((pack / "pack.json").read_text())["task"]  # install_pack verifies the whole pack
    if task in grid.spec.tasks:
        grid.run(only=[f"{task}/demos"])
        print(install_pack(grid, pack).line)


def _grid_of(args):
    """The grid the ``grid`` command's arguments name, and its results folder (None: none)."""
    from .cluster import CellResources
    from .grid import Grid, GridSpec

    profile = args.profile or ("quick" if args.results in (None, "none") else None)
    results = None if args.results == "none" else \
        Path(args.results) if args.results else repo_root() / "data" / "results" / profile
    if profile is None:  # the results' own grid, e.g. an archive's
        spec = Protocol.load(results / "protocol.json").spec()
        profile = json.loads((results / "manifest.json").read_text()).get("profile", "results") \
            if (results / "manifest.json").exists() else "results"
    else:
        spec = GridSpec.from_profile(get_profile(profile))
    options = {"--profile": args.profile, "--root": args.root, "--results": args.results, "--only": args.only,
               "--hours": args.hours, "--executor": None if args.executor == "local" else args.executor,
               "--address": args.address, "--workers": None if args.workers == 1 else args.workers,
               "--train-cpus": args.train_cpus,
               "--device": None if args.device == "cpu" else args.device}
    command = shlex.join(["manipforce-lite", "grid", *(f"{k}={v}" for k, v in options.items() if v is not None)])
    prior = None if args.prior == "none" else args.prior or _archive(profile)
    grid = Grid(spec, args.root or runs_dir(profile) / "grid", results_dir=results,
                about={"profile": profile, "command": command}, device=args.device, prior=prior,
                workers=args.workers if args.executor == "local" else 1,
                resources=None if args.train_cpus is None else CellResources(train=args.train_cpus))
    return grid, results


def _register(spec, results: Path | None) -> None:
    """Write ``spec``'s protocol into a results folder without report trials."""
    if results is None:
        raise SystemExit("--register needs a results folder")
    if any(results.glob("*/done/trials_*.json")):
        raise SystemExit(f"{results}: holds report trials already; a new design's protocol goes into a fresh "
                         f"results folder (move these to an archive first)")
    print(Protocol.for_spec(spec).save(results / "protocol.json"))


def _print_tables(grid, results: Path | None) -> None:
    """The grid's tables as markdown, and the commits its cells ran at."""
    from .report import markdown_tables

    tables = grid.tables()
    protocol = grid.protocol()
    print(markdown_tables(tables, protocol.min_effect if protocol else 0.2), end="")
    if results is not None and (results / "manifest.json").exists():
        commits = json.loads((results / "manifest.json").read_text()).get("commits", {})
        print(f"\ncells ran at {len(commits)} commits: "
              + ", ".join(f"{c[:10]} ({n})" for c, n in sorted(commits.items(), key=lambda kv: -kv[1])))


def _run_grid(grid, args) -> None:
    """Run the grid here or on Ray, then write and print its tables and draw them."""
    from .viz import plot_grid_tables

    if args.executor == "ray":
        from .cluster import CellResources, run_on_ray

        if args.hours is not None or args.workers != 1:
            raise SystemExit("--hours and --workers are a local run's; on a cluster, Ray places the cells and the "
                             "driver is stopped by hand (rerun to continue)")
        run_on_ray(grid, only=args.only, address=args.address, resources=grid.resources or CellResources())
    elif args.summarize:
        if grid.results_dir is None:
            raise SystemExit("--summarize needs a results folder")
        taken = grid.summarize_local()
        print(f"{grid.results_dir}: {len(taken)} cells summarized from {grid.root}")
    else:
        grid.run(only=args.only, budget_s=None if args.hours is None else args.hours * 3600)
    tables = grid.tables()
    paths = grid.write_tables(tables=tables)
    png = io.BytesIO()
    plot_grid_tables(tables).savefig(png, format="png", dpi=100)
    write_bytes_atomic(Path(paths["table_i"]).parent / "grid.png", png.getvalue())
    for name, table in tables.items():
        if len(table):
            print(f"\n{name} ({paths[name]}):")
            print(table.drop(columns=["damage"]).to_string(index=False, float_format=lambda v: f"{v:.3g}"))


def _tool(store_path: str):
    from .gravity import ToolParams
    from .recording import RecordingStore

    return ToolParams.from_dict(RecordingStore.open(store_path).meta(0)["tool"])


def _evaluate(args) -> None:
    from .baselines import blind_policy, load_blind_script
    from .evaluate import evaluate_expert, evaluate_policy, summarize
    from .model import load_policy
    from .sim.rollout import RolloutSpec

    if args.seeds == "report":  # as the grid's: only under a committed protocol, on its block
        from .protocol import Protocol, ProtocolError

        if args.protocol is None:
            raise ProtocolError("--seeds report runs only under a committed protocol: give --protocol "
                                "data/results/<profile>/protocol.json (development seeds are for everything else)")
        block = Protocol.load(args.protocol).spec().report_seeds()
        if args.trials > len(block):
            raise ProtocolError(f"{args.protocol}: registers {len(block)} report seeds, not {args.trials}")
        seeds = block[:args.trials]
    else:
        seeds = DEVELOPMENT_SEEDS.seeds(args.trials)
    if args.expert:
        trials = evaluate_expert(args.task, seeds, progress=True)
    else:
        policy = load_policy(args.policy, map_location=args.device).eval() if args.policy else \
            blind_policy(load_blind_script(args.task, args.blind))
        trials = evaluate_policy(policy, args.task, seeds, _tool(args.tool_from),
                                 RolloutSpec(max_duration_s=args.max_duration), progress=True)
    write_bytes_atomic(args.out, trials.to_csv(index=False).encode())
    summary = summarize(trials)
    print(f"{args.task}: {summary['successes']}/{summary['trials']} = {summary['success_rate']:.0%} "
          f"(95 % CI {summary['ci95_low']:.0%}-{summary['ci95_high']:.0%}), lenient {summary['lenient_successes']}, "
          f"damage {summary['damage'] or 'none'}; {args.seeds} seeds {seeds[0]}-{seeds[-1]}; trials in {args.out}")


def _search_blind(args) -> None:
    from .baselines import search_blind_scripts

    seeds = DEVELOPMENT_SEEDS.seeds(args.seeds, offset=1000)
    prefixes = [int(n) for n in args.prefixes.split(",") if n]
    best, table = search_blind_scripts(args.task, seeds, _tool(args.tool_from), n_points=args.points,
                                       first_seeds=args.first_seeds, keep=args.keep, max_duration_s=args.max_duration,
                                       workers=args.workers, prefixes=prefixes)
    out = Path(args.out)
    write_json_atomic(out, dataclasses.asdict(best))
    write_bytes_atomic(out.with_suffix(".csv"), table.to_csv(index=False).encode())
    kept = table.dropna(subset=["successes"]).sort_values("successes", ascending=False).iloc[0]
    print(f"{args.task}: best of {len(table)} scripts {int(kept['successes'])}/{int(kept['trials'])} on development "
          f"seeds {seeds[0]}-{seeds[-1]}: {best}; {out}, {out.with_suffix('.csv')}")
    if prefixes:
        from .baselines import search_growth

        growth = search_growth(table, args.keep, sorted({*prefixes, args.points}))
        print("best found by search size: " + ", ".join(f"{r.n_points} points {r.successes}/{r.trials}"
                                                        for r in growth.itertuples()))


if __name__ == "__main__":
    sys.exit(main())
