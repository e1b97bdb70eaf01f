"""``manipforce-lite`` command line: run the notebooks (``reproduce``) without opening Jupyter,
record demonstrations (``collect``), print the device's marker sheets (``markers``)."""

from __future__ import annotations

import argparse
import sys

from .config import PROFILES, hardware_dir, runs_dir


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="manipforce-lite", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    reproduce = commands.add_parser("reproduce", help="run every notebook in order with papermill")
    reproduce.add_argument("--profile", default="quick", choices=sorted(PROFILES))
    reproduce.add_argument("--seed", type=int, default=None, help="override the profile's seed")
    reproduce.add_argument("--only", default=None, help="run only notebooks whose name contains this")
    reproduce.add_argument("--output-dir", default=None, help="default: runs/<profile>/")
    markers = commands.add_parser("markers", help="write printable marker and ChArUco sheets (PDF + PNG)")
    markers.add_argument("--out", default=None, help="default: hardware/print/")
    markers.add_argument("--dpi", type=int, default=300)
    collect = commands.add_parser("collect", help="record simulated demonstrations into a zarr store")
    collect.add_argument("--task", default="gear_assembly")
    collect.add_argument("--episodes", type=int, required=True)
    collect.add_argument("--out", required=True, help="store path (created or appended to)")
    collect.add_argument("--first-seed", type=int, default=0)
    collect.add_argument("--tracker", choices=["truth", "rendered"], default="truth",
                         help="tracker from ground truth + noise (fast) or from rendered 1280x720 frames")
    collect.add_argument("--wrist-px", type=int, default=96)
    args = parser.parse_args(argv)

    if args.command == "reproduce":
        from .runner import run_all

        results = run_all(args.profile, args.output_dir, seed=args.seed, only=args.only)
        total = sum(seconds for _, seconds in results)
        out = args.output_dir or runs_dir(args.profile)
        print(f"\n{len(results)} notebook(s) in {total:.0f} s; executed notebooks, figures and "
              f"results are in {out}")
    elif args.command == "collect":
        from .sim.collect import RecorderSpec, collect_demonstrations

        store = collect_demonstrations(args.task, args.episodes, args.out, first_seed=args.first_seed,
                                       recorder=RecorderSpec(wrist_px=args.wrist_px, tracker=args.tracker))
        demos = [store.meta(i) for i in range(len(store)) if store.meta(i).get("kind") == "demonstration"]
        print(f"{store.path}: {len(demos)} demonstrations ({sum(d['success'] for d in demos)} successful), "
              f"{store.nbytes_stored() / 1e6:.1f} MB")
    elif args.command == "markers":
        from .markers import write_print_sheets

        for path in write_print_sheets(args.out or hardware_dir() / "print", dpi=args.dpi):
            print(path)
        print("print at 100 % (no fit-to-page) and check the 50 mm bar")
    return 0


if __name__ == "__main__":
    sys.exit(main())
