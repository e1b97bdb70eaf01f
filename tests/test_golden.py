"""Golden outputs: numbers a refactor must not change.

Each expert's episode (seed 0, not recorded), gear's under DART noise, one recorded gear
demonstration, FMT's forward pass and sampled chunk (random weights, seed 0), one closed-loop
rollout of that policy and a few training steps are reduced to a few statistics and compared
with ``tests/golden.json``. A change that is meant to
change them (a task's physics fixed, the model's layout changed) regenerates the file with
``PYTHONPATH=tests python tests/test_golden.py`` and says so in its commit.
"""

import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch

from manipforce_lite.gravity import ToolParams
from manipforce_lite.model import FMTConfig, FMTPolicy
from manipforce_lite.sim.collect import Collector, RecorderSpec, TargetNoise
from manipforce_lite.sim.rollout import RolloutSpec, rollout
from manipforce_lite.sim.tasks import TASKS, get_task
from manipforce_lite.train import TrainSpec, train
from manipforce_lite.windowing import Normalizer
from test_train import _dataset as train_dataset
from test_train import _policy as train_policy

GOLDEN = Path(__file__).with_name("golden.json")
SMALL = dict(image_px=32, lite_grid=2, d_model=32, n_heads=2, decoder_layers=1, decoder_heads=2, dropout=0.0)
NOISE = TargetNoise(amplitude_m=0.002, amplitude_deg=1.0, fraction=0.3)
TOOL = ToolParams(0.7, np.array([0.01, 0.01, 0.03]), np.array([0.8, -0.6, 1.1]), np.array([0.16, -0.12, 0.04]))


def _stats(values) -> list[float]:
    """Mean, standard deviation and the first and last values of an array, flattened."""
    flat = np.asarray(values, dtype=np.float64).ravel()
    return [float(flat.mean()), float(flat.std()), float(flat[0]), float(flat[-1])]


def expert_episode(task: str, noise: TargetNoise | None = None) -> dict:
    """Seed 0 of ``task``'s expert, unrecorded (its executed target perturbed by ``noise``): its
    outcome and phase times."""
    with Collector(get_task(task), None) as collector:
        result = collector.run(0, noise)
    return {"success": bool(result.success), "duration_s": result.duration_s,
            "phases": [[name, t] for name, t in result.phases], "mean_force_n": result.mean_force_n,
            "peak_force_n": result.peak_force_n}


def recorded_demonstration() -> dict:
    """Gear's demonstration seed 1, recorded at 32 px: every stream's length and statistics."""
    with Collector(get_task("gear_assembly"), RecorderSpec(wrist_px=32)) as collector:
        episode = collector.run(1).episode
    return {name: {"n": len(stream), "time_s": _stats(stream.time_s), "data": _stats(stream.data)}
            for name, stream in sorted(episode.streams.items())}


def _policy() -> FMTPolicy:
    torch.manual_seed(0)
    norm = Normalizer(np.zeros(10), np.full(10, 0.01), np.zeros(6), np.full(6, 5.0))
    return FMTPolicy(FMTConfig(**SMALL), norm).eval()


def model_outputs() -> dict:
    """FMT's observation tokens and one sampled chunk, random weights and inputs (seed 0)."""
    policy = _policy()
    config = policy.config
    g = torch.Generator().manual_seed(0)
    obs = {k: torch.rand(2, config.n_obs_frames, 3, config.image_px, config.image_px, generator=g)
           for k in ("cam_wide", "cam_close")}
    obs["ft"] = torch.randn(2, config.n_ft, 6, generator=g)
    with torch.no_grad():
        tokens = policy.observation_tokens({**obs, "ft": policy.normalize_ft(obs["ft"])})
        chunk = policy.predict_action(obs, generator=torch.Generator().manual_seed(1))
    return {"tokens": _stats(tokens), "chunk": _stats(chunk)}


def closed_loop() -> dict:
    """The random-weight policy on gear seed 3 for 1 s: where the TCP and its target went."""
    policy = _policy()
    torch.manual_seed(0)  # the diffusion noise's generator
    with Collector(get_task("gear_assembly"), RecorderSpec(wrist_px=32)) as collector:
        result = rollout(policy, collector.task, 3, TOOL, RolloutSpec(max_duration_s=1.0), collector=collector)
    return {"tcp": _stats(result.log["tcp"]), "target_tcp": _stats(result.log["target_tcp"])}


def training(tmp: Path) -> dict:
    """A few steps of the training loop on test_train's synthetic windows: losses, learning rates
    and the validation loss."""
    dataset, norm = train_dataset()
    spec = TrainSpec(steps=6, batch_size=8, lr=1e-3, warmup_steps=2, val_every=3, checkpoint_every=3)
    history = train(train_policy(norm), dataset, spec, tmp / "run", val_set=dataset, progress=False)
    return {key: history[key] for key in ("loss", "lr", "val_loss")}


def measure() -> dict:
    return {"experts": {task: expert_episode(task) for task in sorted(TASKS)},
            "noisy_expert": expert_episode("gear_assembly", NOISE),
            "demonstration": recorded_demonstration(), "model": model_outputs(), "rollout": closed_loop(),
            "training": training(Path(tempfile.mkdtemp()))}


@pytest.fixture(scope="module")
def golden() -> dict:
    return json.loads(GOLDEN.read_text())


def _close(measured, stored, where: str) -> None:
    """Walk both structures; names and counts equal, floats close. A refactor that changes the
    numbers changes them far more than the tolerances, which absorb what another CPU's vector
    paths do to the last bits (1e-4 relative; the phases' and the episode's times within two
    control steps at 200 Hz, where such a difference can move a threshold crossing by one)."""
    if isinstance(stored, dict):
        assert sorted(measured) == sorted(stored), f"{where}: keys differ"
        for key in stored:
            _close(measured[key], stored[key], f"{where}.{key}")
    elif isinstance(stored, list):
        assert len(measured) == len(stored), f"{where}: length {len(measured)} != {len(stored)}"
        for i, (m, s) in enumerate(zip(measured, stored)):
            _close(m, s, f"{where}[{i}]")
    elif isinstance(stored, float):
        timing = ".phases" in where or where.endswith(".duration_s")
        tolerance = {"abs": 0.011} if timing else {"rel": 1e-4, "abs": 1e-6}
        assert measured == pytest.approx(stored, **tolerance), f"{where}: {measured} != {stored}"
    else:
        assert measured == stored, f"{where}: {measured!r} != {stored!r}"


@pytest.mark.parametrize("task", sorted(TASKS))
def test_each_experts_episode_is_unchanged(golden, task):
    _close(json.loads(json.dumps(expert_episode(task))), golden["experts"][task], f"experts.{task}")


def test_an_expert_under_dart_noise_is_unchanged(golden):
    _close(json.loads(json.dumps(expert_episode("gear_assembly", NOISE))), golden["noisy_expert"], "noisy_expert")


def test_a_recorded_demonstration_is_unchanged(golden):
    _close(json.loads(json.dumps(recorded_demonstration())), golden["demonstration"], "demonstration")


def test_fmts_forward_pass_and_sampled_chunk_are_unchanged(golden):
    _close(model_outputs(), golden["model"], "model")


def test_a_few_training_steps_are_unchanged(golden, tmp_path):
    _close(training(tmp_path), golden["training"], "training")


def test_one_closed_loop_rollout_is_unchanged(golden):
    _close(closed_loop(), golden["rollout"], "rollout")


if __name__ == "__main__":
    GOLDEN.write_text(json.dumps(measure(), indent=1) + "\n")
    print(f"wrote {GOLDEN}", file=sys.stderr)
