"""Robot execution in simulation: a policy drives the same device, under the same compliance
controller, with the same sensors as the demonstrations.

Every 1/30 s (the wrist cameras' rate) the runner builds an observation like a training window:
the last T_img wrist frames and the F/T window ending now, gravity-compensated exactly as the
demonstrations were (IMU filter, the identified tool). The policy returns a chunk of H actions;
the first ``n_action_steps`` are executed, one per frame, by accumulating each TCP-frame delta
onto the controller's **target** (as the official evaluation does), not onto the measured pose:
in contact the target runs ahead of the device, and that offset is what presses (up to safety
limits on the offset and on the rotation, like a robot's force and torque limits). A policy
with anchored actions (``FMTConfig.action_frame``) states each frame's target in the TCP frame
measured when it planned the chunk instead (``env.planned_chunk``). Then the
policy is asked again (receding horizon). With ``RolloutSpec.ensemble_decay`` the chunks
overlap instead: the policy is asked every ``n_action_steps`` frames and each frame executes the
weighted average of every prediction made for it (ACT's temporal ensembling).

Latency: the simulation pauses while the policy computes, so a chunk starts at the frame it was
computed from (zero latency in simulated time). A real robot acts one inference later.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence

import numpy as np
import torch

from ..gravity import ToolParams
from ..model import FMTConfig
from ..windowing import EpisodeArrays
from .collect import Collector, RecorderSpec
from .env import FT_SOURCES, ManipForceEnv, RolloutResult, RolloutSpec, official_executor, planned_chunk
from .tasks import Task

__all__ = ["RolloutSpec", "RolloutResult", "ReplayPolicy", "ActionSchedule", "FT_SOURCES", "EXECUTOR_OPTIONS",
           "executor_options", "demonstrated_widths", "policy_inputs", "rollout", "rollout_batch"]

# Executors by name: replanning every k frames with the latest chunk (replan_<k>; replan_8, the kit's
# first executor), ACT's temporal ensembling (a chunk every frame, weights exp(-0.01 k)), the
# official executor's per-task delta scales and gripper vote, together and the vote alone (vote:
# replanning every 8 frames; vote_<k>: every k, the vote seeing k predictions a chunk).
EXECUTOR_OPTIONS = ("replan_8", "replan_4", "replan_2", "replan_1", "ensemble", "official", "vote", "vote_4",
                    "vote_2")


def executor_options(task: str, max_duration_s: float, names: Sequence[str] = EXECUTOR_OPTIONS) -> dict[str, RolloutSpec]:
    """The named executors (:data:`EXECUTOR_OPTIONS`) of ``task``, each a RolloutSpec with the
    time limit ``max_duration_s``."""
    base = RolloutSpec(max_duration_s=max_duration_s)
    official = official_executor(task)
    made = {"ensemble": dataclasses.replace(base, n_action_steps=1, ensemble_decay=0.01),
            "official": dataclasses.replace(base, **official),
            "vote": dataclasses.replace(base, gripper_vote=official["gripper_vote"])}
    out = {}
    for name in names:
        if name.startswith("replan_") and name[7:].isdigit():
            out[name] = dataclasses.replace(base, n_action_steps=int(name[7:]))
        elif name.startswith("vote_") and name[5:].isdigit():
            out[name] = dataclasses.replace(made["vote"], n_action_steps=int(name[5:]))
        elif name in made:
            out[name] = made[name]
        else:
            raise ValueError(f"unknown executor {name!r}; choose among {EXECUTOR_OPTIONS} (replan_k, vote_k for any k)")
    return out


class ReplayPolicy:
    """Replays actions (N, 10) open loop, ignoring what it observes: a check of the executor,
    of what an action stream makes the device do (tracked vs commanded), and the runner of the
    blind baseline's scripts. It observes nothing (``observes = False``), so the rollout renders
    no images for it.

    Each call returns the next chunk and advances by ``n_action_steps`` (the rollout's); after
    the last action it holds still with the last gripper width.
    """

    observes = False

    def __init__(self, actions: np.ndarray, n_action_steps: int = 8, config: FMTConfig = FMTConfig(use_ft=False)):
        self.actions = np.asarray(actions, dtype=np.float64)
        if self.actions.ndim != 2 or self.actions.shape[1] != config.action_dim or not len(self.actions):
            raise ValueError(f"actions must be (N >= 1, {config.action_dim}), got {self.actions.shape}")
        self.config, self.n_action_steps, self._next = config, n_action_steps, 0

    @property
    def duration_s(self) -> float:
        """How long the actions last at the image rate."""
        return len(self.actions) / self.config.image_rate_hz

    def reset(self) -> None:
        """Start again from the first action (a new trial)."""
        self._next = 0

    def predict_action(self, obs: dict) -> torch.Tensor:
        hold = np.array([0, 0, 0, 1.0, 0, 0, 0, 1.0, 0, self.actions[-1, 9]])
        chunk = np.array([self.actions[i] if i < len(self.actions) else hold
                          for i in range(self._next, self._next + self.config.horizon)])
        self._next += self.n_action_steps
        return torch.from_numpy(chunk[None])


class ActionSchedule:
    """Which action each frame executes, from the chunks a policy predicted.

    ``add(frame, chunk)`` records a (H, 10) chunk predicted at ``frame`` (its row j is meant for
    frame ``frame + j``); ``action(frame)`` is the action to execute there: without
    ``ensemble_decay``, the row of the latest chunk; with it, the average of every row predicted
    for that frame, the k-th oldest weighted ``exp(-ensemble_decay * k)``. Averaged
    ``rotation_6d`` columns are re-orthonormalized where the delta is decoded
    (:func:`~manipforce_lite.geometry.decode_pose_delta`).
    """

    def __init__(self, ensemble_decay: float | None = None):
        self.ensemble_decay = ensemble_decay
        self._rows: dict[int, list[np.ndarray]] = {}

    def add(self, frame: int, chunk: np.ndarray) -> None:
        for j, row in enumerate(np.asarray(chunk, dtype=np.float64)):
            rows = self._rows.setdefault(frame + j, [])
            if self.ensemble_decay is None:
                rows.clear()  # the latest chunk replaces what earlier ones predicted
            rows.append(row)

    def action(self, frame: int) -> np.ndarray:
        """The (10,) action of ``frame`` (KeyError if no chunk reached it); forgets the frames before."""
        for old in [f for f in self._rows if f < frame]:
            del self._rows[old]
        rows = self._rows.get(frame)
        if not rows:
            raise KeyError(f"no chunk predicted an action for frame {frame}: replan at least every horizon")
        if self.ensemble_decay is None:
            return rows[-1]
        weights = np.exp(-self.ensemble_decay * np.arange(len(rows)))
        return np.tensordot(weights / weights.sum(), np.stack(rows), axes=1)


def demonstrated_widths(policy) -> tuple[float, float] | None:
    """(holding, opening) gripper widths (m) a policy was shown: an FMTPolicy's, the range its
    normalizer maps to [-1, 1] (the narrowest and widest demonstrated commands, at least 0: jaws
    that stay closed are tracked with noise of either sign); a replayed script's, its own
    narrowest and widest; None for anything else."""
    if hasattr(policy, "unnormalize_actions"):
        # In float64, so that without a compander the ends are offset -+ scale exactly as before.
        ends = torch.zeros((2, 10), dtype=torch.float64, device=policy.action_scale.device)
        ends[:, 9] = torch.tensor([-1.0, 1.0])
        with torch.no_grad():
            narrow, wide = policy.unnormalize_actions(ends)[:, 9].tolist()
        return max(narrow, 0.0), max(wide, 0.0)
    if isinstance(policy, ReplayPolicy):
        return float(policy.actions[:, 9].min()), float(policy.actions[:, 9].max())
    return None


def rollout(policy, task: Task, seed: int, tool: ToolParams, spec: RolloutSpec = RolloutSpec(), *,
            wrist_px: int | None = None, collector: Collector | None = None,
            on_frame: Callable | None = None, ft_donor: EpisodeArrays | None = None) -> RolloutResult:
    """Run ``policy`` (an FMTPolicy, or anything with ``config`` and ``predict_action``) on the
    task from ``seed``, as :class:`~manipforce_lite.sim.env.ManipForceEnv` executes actions: a
    chunk of H actions per call, its first ``spec.n_action_steps`` executed one per frame, then
    the next call on the window ending at that frame. ``collector`` reuses a scene (its
    recorder sets the wrist image size); ``ft_donor``: another trial's compensated F/T, for
    ``spec.ft_source == "other_trial"``. A ``spec.gripper_vote`` votes on the policy's
    :func:`demonstrated_widths`. The diffusion noise comes from torch's global generator."""
    if spec.ft_source == "other_trial" and ft_donor is None:
        raise ValueError("ft_source 'other_trial' needs an ft_donor (another trial's F/T)")
    observes = getattr(policy, "observes", True)
    own = collector is None
    if own:
        collector = Collector(task, RecorderSpec(wrist_px=wrist_px or policy.config.image_px) if observes else None)
    try:
        env = _environment(policy, collector, tool, spec, ft_donor, on_frame)
        env.begin(seed)
        return _run_lockstep(policy, [env], spec, generators=None)[0]
    finally:
        if own:
            collector.close()


def rollout_batch(policy, collectors: Sequence[Collector], seeds: Sequence[int], tool: ToolParams,
                  spec: RolloutSpec = RolloutSpec(), *, ft_donors: Sequence[EpisodeArrays] | None = None,
                  inference_batch: int | None = None) -> list[RolloutResult]:
    """Trials of an FMTPolicy from ``seeds`` in lockstep, one scene (``collectors``) each, the
    policy asked once per planning frame for every trial still running (one batched inference:
    several times cheaper per trial than a call each). Trial k's diffusion noise comes from its
    own generator seeded with its seed, as :func:`~manipforce_lite.evaluate.evaluate_policy`
    seeds a trial run alone, so the two draw the same noise. Each trial's ``inference_s`` is its
    share of the batched calls.

    Batched kernels round differently at each batch size (about 1e-6 in a feature), so without
    ``inference_batch`` a trial can part from its run alone or beside other trials. With it,
    every call runs on exactly that many rows (the running trials', then copies of the first
    one's with zero noise, whose chunks are dropped): the kernels see one shape, each row's
    result depends on its own inputs alone (checked in ``tests/test_rollout.py``), and a trial's
    result is the same whatever trials share its calls, alone included."""
    if len(collectors) != len(seeds) or not len(seeds):
        raise ValueError(f"need one collector per seed, got {len(collectors)} for {len(seeds)}")
    if inference_batch is not None and inference_batch < len(seeds):
        raise ValueError(f"inference_batch {inference_batch} is less than the {len(seeds)} trials run at once")
    if spec.ft_source == "other_trial" and (ft_donors is None or len(ft_donors) != len(seeds)):
        raise ValueError("ft_source 'other_trial' needs one ft_donor per seed (other trials' F/T)")
    if hasattr(policy, "reset") or not getattr(policy, "observes", True):
        raise ValueError("a policy with a state of its own (a replay) runs one trial at a time: use rollout")
    envs = []
    for k, (collector, seed) in enumerate(zip(collectors, seeds)):
        envs.append(_environment(policy, collector, tool, spec, ft_donors[k] if ft_donors is not None else None, None))
        envs[-1].begin(int(seed))
    return _run_lockstep(policy, envs, spec, generators=[torch.Generator().manual_seed(int(s)) for s in seeds],
                         inference_batch=inference_batch)


def _environment(policy, collector: Collector, tool, spec: RolloutSpec, ft_donor, on_frame) -> ManipForceEnv:
    """The environment a policy's trial runs in, after checking the policy and the executor agree."""
    config, observes = policy.config, getattr(policy, "observes", True)
    if observes and collector.recorder is None:
        raise ValueError("a policy that observes needs a collector with a recorder (its wrist cameras)")
    if spec.n_action_steps > config.horizon:
        raise ValueError(f"n_action_steps {spec.n_action_steps} is more than the policy's horizon {config.horizon}")
    if getattr(policy, "n_action_steps", spec.n_action_steps) != spec.n_action_steps:  # a replay advances by its own
        raise ValueError(f"the policy advances {policy.n_action_steps} actions a call, the executor "
                         f"{spec.n_action_steps} frames: make them the same")
    return ManipForceEnv(collector=collector, observation=config, tool=tool, rollout_spec=spec, observes=observes,
                         ft_donor=ft_donor, gripper_widths_m=demonstrated_widths(policy) if spec.gripper_vote else None,
                         on_frame=on_frame)


def _run_lockstep(policy, envs: list[ManipForceEnv], spec: RolloutSpec, generators,
                  inference_batch: int | None = None) -> list[RolloutResult]:
    """Run begun environments frame by frame until each has ended: every ``n_action_steps`` frames
    the policy is asked for a chunk for each one still running (all at once where ``generators``
    are given, one per environment, padded to ``inference_batch`` rows; else the single
    environment's call on the global RNG)."""
    observes = getattr(policy, "observes", True)
    n = len(envs)
    schedules = [ActionSchedule(spec.ensemble_decay) for _ in envs]
    calls, inference_s, results = [0] * n, [0.0] * n, [None] * n
    running, frame = list(range(n)), 0
    while running:
        if frame % spec.n_action_steps == 0:
            observations = [envs[i].observation() if observes else {} for i in running]
            started = time.perf_counter()
            chunks = _chunks(policy, observations, None if generators is None else [generators[i] for i in running],
                             inference_batch)
            share = (time.perf_counter() - started) / len(running)
            for i, chunk in zip(running, chunks):
                schedules[i].add(frame, planned_chunk(chunk, envs[i].device.tcp_pose(), envs[i].config.action_frame))
                calls[i], inference_s[i] = calls[i] + 1, inference_s[i] + share
        still = []
        for i in running:
            env = envs[i]
            if env.act(schedules[i].action(frame)) or not env.advance():
                results[i] = dataclasses.replace(env.result(), policy_calls=calls[i], inference_s=inference_s[i])
            else:
                still.append(i)
        running, frame = still, frame + 1
    return results


def policy_inputs(observations: list[dict], device: str | torch.device = "cpu") -> dict[str, torch.Tensor]:
    """Environment observations (:meth:`ManipForceEnv.observation`: numpy, frames (T, S, S, 3)
    uint8, F/T (T_ft, 6) N and N m) as one batch of a policy's input: frames (B, T, 3, S, S)
    float in [0, 1], everything else stacked as it is, on ``device``."""
    tensors = {}
    for name in observations[0]:
        values = [obs[name] for obs in observations]
        if name.startswith("cam_"):
            tensors[name] = torch.from_numpy(np.stack(values).transpose(0, 1, 4, 2, 3)).float() / 255.0
        else:
            tensors[name] = torch.from_numpy(np.stack(values))
    return {k: v.to(device) for k, v in tensors.items()}


def _chunks(policy, observations: list[dict], generators: list | None,
            inference_batch: int | None = None) -> list[np.ndarray]:
    """One policy call on environment observations (numpy, images H x W x 3 uint8) -> a (H, 10)
    chunk each; with ``generators``, one batched call whose starting noise each draws from its
    own, on ``inference_batch`` rows if given (padded with copies of the first observation)."""
    n = len(observations)
    if inference_batch is not None:
        observations = observations + [observations[0]] * (inference_batch - n)
    device = next(policy.parameters()).device if hasattr(policy, "parameters") else "cpu"
    tensors = policy_inputs(observations, device)
    if generators is None:
        if len(observations) != 1:
            raise ValueError("several environments need a generator each")
        chunks = policy.predict_action(tensors)
    else:
        shape = (1, policy.config.horizon, policy.config.action_dim)
        noise = torch.cat([torch.randn(shape, generator=g) for g in generators]
                          + [torch.zeros(shape)] * (len(observations) - n))
        chunks = policy.predict_action(tensors, noise=noise)[:n]
    return list(chunks.cpu().numpy().astype(np.float64))
