"""Each chapter's wall time in a profile, as a lab class meets it; prints JSON.

    .venv/bin/python benchmarks/bench_chapters.py --profile class [--alone] [--only 06]
        [--out runs/bench_chapters_<profile>[_alone].json]

The executed notebooks and what they wrote stay in ``runs/bench_chapters/<profile>[_alone]/``
(replaced by the next run).

``--alone``: every chapter in a folder of its own, empty, so it first makes what it reads (a
chapter a class starts without the ones before: 06 records 03's demonstrations; in ``class`` it
then takes the shipped trainings of ``data/packs/class/``). Without it the chapters run in order
in one folder, each reusing what the one before made (``make reproduce``). The times are the
notebooks' own (``runtime_s`` of each results JSON: from its first code cell to its last) beside
the papermill run's wall time (kernel start and figures included). Run it with nothing else on the
CPU: the numbers go into the README's chapter table and notebook 00's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import time
from pathlib import Path

from manipforce_lite.config import MAIN_TASK, PROFILES, repo_root
from manipforce_lite.files import write_json_atomic
from manipforce_lite.runner import notebook_paths, run_notebook


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--profile", default="class", choices=sorted(PROFILES))
    parser.add_argument("--alone", action="store_true", help="each chapter in an empty folder of its own")
    parser.add_argument("--only", default=None, help="the chapters whose name contains this")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()

    chapters = [p for p in notebook_paths() if not p.name.startswith("00_") and (args.only is None or args.only in p.name)]
    suffix = "_alone" if args.alone else ""
    work = repo_root() / "runs" / "bench_chapters" / f"{args.profile}{suffix}"
    shutil.rmtree(work, ignore_errors=True)
    rows = {}
    for path in chapters:
        folder = work / (path.stem if args.alone else "in_order")
        started = time.perf_counter()
        run_notebook(path, args.profile, folder, task=MAIN_TASK if path.name[:2] >= "03" else None)
        wall_s = time.perf_counter() - started
        results = json.loads((folder / f"{path.stem}.json").read_text())
        rows[path.stem] = {"wall_s": round(wall_s, 1), "notebook_s": round(results["runtime_s"], 1)}
        print(json.dumps({path.stem: rows[path.stem]}), flush=True)
    report = {"profile": args.profile, "alone": args.alone, "chapters": rows,
              "total_wall_s": round(sum(r["wall_s"] for r in rows.values()), 1),
              "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count()}}
    out = Path(args.out) if args.out else repo_root() / "runs" / f"bench_chapters_{args.profile}{suffix}.json"
    write_json_atomic(out, report)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
