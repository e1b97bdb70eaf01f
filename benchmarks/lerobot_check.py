"""LeRobot's own code on the kit's export: ``make_dataset`` with its defaults, ``split_dataset``,
``merge_datasets``, ``delete_episodes``, random frame reads, and a few steps of ``lerobot-train`` with its diffusion
policy on the state, both wrist cameras and the F/T window.

LeRobot pins torch, opencv and transformers against the kit's, so it runs in an environment of
its own (made here once, ``--venv``, about 5 GB with the CUDA build of torch it pulls). This
script runs twice: in the kit's interpreter it exports the store (once with the H.264 encoding of
kit versions before keyframes were set, a keyframe every 250 frames, once as exported now), then
it runs itself in LeRobot's interpreter with ``--probe`` on both exports.

    .venv/bin/python benchmarks/lerobot_check.py --store runs/quick/gear_assembly/train.zarr

Prints what each step gives (frames, the task of a frame, the splits' and the merge's sizes, the
seconds of 60 random reads, the training losses) and exits non-zero at the first step that fails.
Not part of ``make test`` (it needs the network for the environment and minutes of CPU).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

LEROBOT = "lerobot==0.4.4"  # the newest release for Python 3.11
READS = 60


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--store", help="a training store (processing.TRAINING_SCHEMA) to export")
    parser.add_argument("--venv", default=str(Path.home() / ".cache" / "manipforce-lite" / "lerobot-0.4.4"),
                        help="LeRobot's environment (made with pip if it is not there)")
    parser.add_argument("--out", default=None, help="where the exports and LeRobot's outputs go (default: a "
                                                   "temporary folder)")
    parser.add_argument("--steps", type=int, default=10, help="training steps of LeRobot's diffusion policy")
    parser.add_argument("--probe", nargs="+", metavar="EXPORT", help=argparse.SUPPRESS)  # inside LeRobot's env
    args = parser.parse_args(argv)
    if args.probe:
        return probe([Path(p) for p in args.probe], args.steps)
    if not args.store:
        parser.error("--store is required")
    python = _lerobot_python(Path(args.venv))
    work = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="lerobot_check."))
    exports = _export(Path(args.store), work)
    return subprocess.call([str(python), __file__, "--steps", str(args.steps), "--probe", *map(str, exports)])


def _lerobot_python(venv: Path) -> Path:
    python = venv / "bin" / "python"
    if not python.exists():
        print(f"making LeRobot's environment in {venv} ({LEROBOT}; several minutes)", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        subprocess.run([str(python), "-m", "pip", "install", "-q", LEROBOT], check=True)
    return python


def _export(store: Path, work: Path) -> list[Path]:
    """The store exported as now, and with a keyframe every 250 frames (the encoding before)."""
    from manipforce_lite.export import KEYFRAME_EVERY, export_lerobot

    out = []
    for name, keyframe_every in (("export", KEYFRAME_EVERY), ("export_gop250", 250)):
        target = work / name
        if not target.exists():
            started = time.perf_counter()
            export_lerobot(store, target, keyframe_every=keyframe_every)
            print(f"{target}: exported in {time.perf_counter() - started:.1f} s", flush=True)
        out.append(target)
    return out


# --- inside LeRobot's environment ---
def probe(exports: list[Path], steps: int) -> int:
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.datasets.dataset_tools import delete_episodes, merge_datasets, split_dataset
    from lerobot.datasets.factory import make_dataset
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    root, *others = exports
    repo_id = f"local/{root.name}"
    info = json.loads((root / "meta" / "info.json").read_text())
    task = info["manipforce_lite"]["task"].replace("_", " ")

    dataset = LeRobotDataset(repo_id, root=root)
    frame = dataset[0]
    _check(frame["task"] == task, f"ds[0]['task'] is {frame['task']!r}, the export's task is {task!r}")
    print(f"LeRobotDataset: {dataset.num_episodes} episodes, {dataset.num_frames} frames; ds[0]['task'] = "
          f"{frame['task']!r}")

    policy = DiffusionConfig(device="cpu", crop_shape=None)
    config = TrainPipelineConfig(dataset=DatasetConfig(repo_id=repo_id, root=str(root)), policy=policy)
    made = make_dataset(config)
    item = made[len(made) // 2]
    shapes = {key: tuple(value.shape) for key, value in item.items() if hasattr(value, "shape")}
    print(f"make_dataset (defaults, ImageNet stats): {len(made)} frames; a frame: {shapes}")

    scratch = Path(tempfile.mkdtemp(prefix="lerobot_probe.", dir=root.parent))
    parts = split_dataset(dataset, {"train": 0.5, "val": 0.5}, output_dir=scratch / "split")
    sizes = {name: (part.num_episodes, part.num_frames) for name, part in parts.items()}
    _check(sum(f for _, f in sizes.values()) == dataset.num_frames, f"the splits' frames {sizes} do not add up "
                                                                      f"to {dataset.num_frames}")
    merged = merge_datasets(list(parts.values()), output_repo_id="local/merged", output_dir=scratch / "merged")
    _check(merged.num_frames == dataset.num_frames, f"the merge has {merged.num_frames} frames, not "
                                                    f"{dataset.num_frames}")
    kept = delete_episodes(dataset, [0], output_dir=scratch / "deleted")
    lost = dataset.meta.episodes[0]["length"]
    _check(kept.num_frames == dataset.num_frames - lost, f"deleting episode 0 ({lost} frames) left {kept.num_frames} "
                                                          f"of {dataset.num_frames}")
    print(f"split_dataset: {sizes} (episodes, frames); merge_datasets: {merged.num_episodes} episodes, "
          f"{merged.num_frames} frames; delete_episodes([0]): {kept.num_episodes} episodes, {kept.num_frames} frames")

    for export in exports:
        _time_reads(export)

    command = [str(Path(sys.executable).with_name("lerobot-train")), f"--dataset.repo_id={repo_id}",
               f"--dataset.root={root}", "--policy.type=diffusion", "--policy.device=cpu", "--policy.push_to_hub=false",
               "--policy.crop_shape=null", f"--steps={steps}", "--batch_size=4", "--num_workers=0", "--log_freq=1",
               f"--save_freq={steps}", "--wandb.enable=false", f"--output_dir={scratch / 'train'}"]
    print("lerobot-train " + " ".join(command[1:]), flush=True)
    subprocess.run(command, check=True)
    saved = next((scratch / "train").rglob("train_config.json"))
    inputs = json.loads(saved.read_text())["policy"]["input_features"]
    print(f"trained {steps} steps on {sorted(inputs)}")
    _check("observation.environment_state" in inputs, "the F/T window did not reach the policy's inputs")
    return 0


def _time_reads(export: Path) -> None:
    """Seconds of ``READS`` random frames: whole items of the dataset (LeRobot's default decoder),
    and the wide camera's frames alone through LeRobot's decoder, each backend (what the videos'
    keyframes change)."""
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.datasets.video_utils import decode_video_frames

    dataset = LeRobotDataset(f"local/{export.name}", root=export)
    indices = np.random.default_rng(0).integers(0, dataset.num_frames, READS)
    dataset[0]  # the decoder's first opening is not a read
    started = time.perf_counter()
    for i in indices:
        dataset[int(i)]
    line = f"{export.name}: {READS} random items in {time.perf_counter() - started:.2f} s"
    video = export / "videos" / "observation.images.cam_wide" / "chunk-000" / "file-000.mp4"
    for backend in ("torchcodec", "pyav"):
        decode_video_frames(video, [0.0], 1e-4, backend)
        started = time.perf_counter()
        for i in indices:
            decode_video_frames(video, [float(i) / dataset.fps], 1e-4, backend)
        line += f"; {READS} frames of one camera, {backend}: {time.perf_counter() - started:.2f} s"
    print(line, flush=True)


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise SystemExit(f"FAILED: {message}")


if __name__ == "__main__":
    sys.exit(main())
