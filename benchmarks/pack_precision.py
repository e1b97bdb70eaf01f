"""Whether the class pack's half-precision policies act as the full-precision ones they were
rounded from: both run on the same development seeds, paired; prints JSON.

    .venv/bin/python benchmarks/pack_precision.py --trained runs/full/grid [--class-root runs/class/grid]
        [--methods fmt_seed0,rgb_only_seed0] [--n-seeds 40]

``--trained``: a grid root holding the cells the pack was made from (full precision, e.g. the
`full` grid's gear seed-0 cells); ``--class-root``: a class grid that took the pack (chapter 03 or
any later chapter in ``class`` makes one). Development seeds 52000 on, the class grid's executor;
the class grid's blind script on the same seeds beside them (chapter 08 in ``class`` searches it).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import manipforce_lite  # noqa: F401  (first: offscreen GL back end)

from manipforce_lite.baselines import blind_policy, load_blind_script
from manipforce_lite.config import DEVELOPMENT_SEEDS, get_profile, repo_root
from manipforce_lite.evaluate import evaluate_policy, paired_contrast
from manipforce_lite.grid import Grid, GridSpec
from manipforce_lite.model import load_policy
from manipforce_lite.pack import pack_dir, read_pack


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trained", required=True, help="the grid root the pack's cells came from")
    parser.add_argument("--class-root", default=str(repo_root() / "runs" / "class" / "grid"))
    parser.add_argument("--methods", default="fmt_seed0,rgb_only_seed0")
    parser.add_argument("--n-seeds", type=int, default=40)
    args = parser.parse_args()

    task = read_pack(pack_dir("class"))["task"]
    packed = Grid(GridSpec.from_profile(get_profile("class")), args.class_root)
    seeds = DEVELOPMENT_SEEDS.seeds(args.n_seeds, offset=2000)
    spec, tool = packed.spec.rollout_spec(task), packed.tool(task)
    report = {"task": task, "seeds": [seeds[0], seeds[-1]], "methods": {}}
    for method in args.methods.split(","):
        trials = {}
        for name, folder in (("half", packed.task_dir(task) / method), ("full", Path(args.trained) / task / method)):
            trials[name] = evaluate_policy(load_policy(folder / "policy").eval(), task, seeds, tool, spec)
        report["methods"][method] = {"half_successes": int(trials["half"]["success"].sum()),
                                     "full_successes": int(trials["full"]["success"].sum()),
                                     "paired": paired_contrast(trials["half"], trials["full"])}
        print(json.dumps({method: report["methods"][method]}), flush=True)
    blind = packed.task_dir(task) / "blind.json"
    if blind.exists():
        script = load_blind_script(task, blind)
        trials = evaluate_policy(blind_policy(script, spec.n_action_steps), task, seeds, tool, spec)
        report["blind_successes"] = int(trials["success"].sum())
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
