"""Training FMT: AdamW, cosine learning rate with warm-up, EMA of the weights, gradient clipping,
periodic validation, checkpoints, and resuming after an interruption exactly where it stopped.

The official code's settings are the defaults (the paper does not state them): AdamW lr 1e-4,
betas (0.95, 0.999), weight decay 1e-6, cosine schedule with 500 warm-up steps, EMA with power
0.75, batch 64. A run writes into one folder:

    last.pt     the resumable state: weights, EMA weights, optimizer, step, RNG, history
                (written atomically every ``checkpoint_every`` steps and at the end)
    previous.pt the checkpoint before it, resumed from when ``last.pt`` cannot be read (a copy
                cut short, a full disk outside the kit's atomic writes)
    policy/     the EMA policy for inference (model.save_policy: config, normalizer, weights)
    history.json  losses per step, validation losses, learning rates, seconds

Resuming replays the same batches in the same order with the same noise: a run interrupted and
resumed ends with the same weights as one that never stopped (on the same device).
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import tempfile
import time
import warnings
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import torch

from .files import FILE_MODE, write_json_atomic
from .model import FMTPolicy, save_policy

__all__ = ["resolve_device", "TrainSpec", "EMA", "lr_factor", "epoch_order", "run_key", "checkpoint_key", "read_checkpoint",
           "train"]

CHECKPOINT, PREVIOUS_CHECKPOINT = "last.pt", "previous.pt"


def resolve_device(device: str) -> str:
    """The torch device ``device`` names: ``cpu``, ``cuda`` or ``cuda:<n>``, or ``auto`` (the first
    GPU where torch sees one, else the CPU). ValueError for a GPU this machine does not have, or
    a name of none of these forms."""
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cpu":
        return device
    kind, _, index = device.partition(":")
    if kind != "cuda" or (index and not index.isdigit()):
        raise ValueError(f"device {device!r}: choose cpu, cuda, cuda:<n> or auto")
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if count <= int(index or 0):
        raise ValueError(f"device {device!r}: torch sees {count} CUDA device(s) on this machine "
                         f"(torch {torch.__version__}, built for CUDA {torch.version.cuda}); use cpu or auto")
    return device


@dataclass(frozen=True)
class TrainSpec:
    """Optimization settings (the official code's, except the step count, which a profile sets)."""

    steps: int
    batch_size: int = 64
    lr: float = 1e-4
    betas: tuple[float, float] = (0.95, 0.999)
    weight_decay: float = 1e-6
    warmup_steps: int = 500
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999
    grad_clip_norm: float = 1.0
    val_every: int = 100
    checkpoint_every: int = 100
    seed: int = 0
    device: str = "cpu"  # or cuda, cuda:<n>, auto (resolve_device): weights differ in the last bits between devices

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch_size < 1:
            raise ValueError(f"steps and batch_size must be >= 1: {self}")


def lr_factor(step: int, warmup_steps: int, total_steps: int) -> float:
    """Linear warm-up over ``warmup_steps``, then cosine decay to 0 at ``total_steps``."""
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    progress = (step - warmup_steps) / max(1, total_steps - warmup_steps)
    return 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0)))


class EMA:
    """Exponential moving average of a model's weights, with the warm-up of Diffusion Policy:
    decay = 1 - (1 + step)^(-power), capped at ``max_decay`` (early steps follow the model closely)."""

    def __init__(self, model: torch.nn.Module, power: float = 0.75, max_decay: float = 0.9999):
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        self.power, self.max_decay, self.step = power, max_decay, 0

    def decay(self) -> float:
        return min(self.max_decay, 1.0 - (1.0 + self.step) ** -self.power)

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        d = self.decay()
        for ema_p, p in zip(self.model.parameters(), model.parameters()):
            if p.requires_grad:
                ema_p.mul_(d).add_(p.detach(), alpha=1 - d)
        for ema_b, b in zip(self.model.buffers(), model.buffers()):
            ema_b.copy_(b)
        self.step += 1


def epoch_order(n_windows: int, seed: int, epoch: int) -> torch.Tensor:
    """(n_windows,) the order :func:`train` takes a dataset's windows in during ``epoch``: a
    permutation seeded by (seed, epoch), batch b being its entries b*B .. (b+1)*B - 1."""
    return torch.randperm(n_windows, generator=torch.Generator().manual_seed(seed * 100_003 + epoch))


def _batches(dataset, batch_size: int, seed: int, epoch: int, skip: int = 0):
    """The batches of one epoch (:func:`epoch_order`), starting at batch ``skip`` without loading
    the skipped items (their augmentation draws would shift the RNG)."""
    order = epoch_order(len(dataset), seed, epoch)
    n_batches = max(1, len(dataset) // batch_size)
    for b in range(skip, n_batches):
        yield dataset.batch(order[b * batch_size:(b + 1) * batch_size])


def _endless_batches(dataset, batch_size: int, seed: int, epoch: int, skip: int = 0):
    """:func:`_batches` epoch after epoch, from batch ``skip`` of ``epoch``."""
    while True:
        yield from _batches(dataset, batch_size, seed, epoch, skip)
        epoch, skip = epoch + 1, 0


def _checkpoint(policy: FMTPolicy, ema: EMA, optimizer, step: int, history: dict, spec: TrainSpec) -> dict:
    """Everything a run resumes from, bit for bit: weights, EMA, optimizer, RNG states, history."""
    cuda = spec.device.startswith("cuda")
    return {"model": policy.state_dict(), "ema": ema.model.state_dict(), "ema_step": ema.step,
            "optimizer": optimizer.state_dict(), "step": step, "history": json.dumps(history),
            "torch_rng": torch.get_rng_state(), "config": policy.config.to_json(),
            "cuda_rng": torch.cuda.get_rng_state(spec.device) if cuda else None, "train_spec": json.dumps(asdict(spec))}


def _to(batch: dict, device: str) -> dict:
    return {k: v.to(device) for k, v in batch.items()}


@torch.no_grad()
def _validate(model: FMTPolicy, dataset, batch_size: int, device: str, seed: int) -> float:
    """Mean denoising loss over the validation set, with fixed noise (seeded) for comparability."""
    state = torch.get_rng_state()
    torch.manual_seed(seed)
    model.eval()
    total, count = 0.0, 0
    for start in range(0, len(dataset), batch_size):  # in order, through the same batch() as training
        batch = dataset.batch(torch.arange(start, min(start + batch_size, len(dataset))))
        n = len(batch["action"])
        total += model.compute_loss(_to(batch, device)).item() * n
        count += n
    torch.set_rng_state(state)
    return total / max(count, 1)


def _save_state(path: Path, state: dict) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.fchmod(fd, FILE_MODE)
    os.close(fd)
    try:
        torch.save(state, tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def run_key(policy: FMTPolicy, train_set, spec: TrainSpec, data_id: str = "") -> str:
    """What a checkpoint must have been trained on to be resumed: a hash of the model config,
    the TrainSpec, the number of training windows and ``data_id`` (e.g. the store's
    ``fingerprint()``)."""
    text = json.dumps([policy.config.to_json(), asdict(spec), len(train_set), data_id], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def read_checkpoint(out_dir: str | Path, device: str = "cpu") -> tuple[Path, dict] | None:
    """The newest readable checkpoint of a run folder and its state: ``last.pt``, else (with a
    warning naming what was wrong with it) ``previous.pt``; None without either. ValueError
    naming each file and its error if none can be read."""
    out_dir = Path(out_dir)
    errors = []
    for path in (out_dir / CHECKPOINT, out_dir / PREVIOUS_CHECKPOINT):
        if not path.exists():
            continue
        try:
            state = torch.load(path, map_location=device, weights_only=True)
        except Exception as error:  # torn or foreign: zip, pickle, EOF or unpickling errors
            first_line = (str(error).splitlines() or [""])[0][:100]
            errors.append(f"{path}: unreadable ({type(error).__name__}: {first_line})")
            continue
        if not isinstance(state, dict) or "run_key" not in state:
            errors.append(f"{path}: not a training checkpoint (no run key)")
            continue
        if errors:
            warnings.warn(f"{errors[0]}; resuming from {path}", stacklevel=2)
        return path, state
    if errors:
        raise ValueError("no readable checkpoint: " + "; ".join(errors) + "; delete them to train afresh")
    return None


def checkpoint_key(out_dir: str | Path) -> str | None:
    """The run key of the checkpoint in ``out_dir`` (None without one)."""
    found = read_checkpoint(out_dir)
    return None if found is None else found[1]["run_key"]


def _new_history() -> dict:
    return {"step": [], "loss": [], "lr": [], "val_step": [], "val_loss": [], "seconds": 0.0}


def _optimizer_step(policy: FMTPolicy, batch: dict, optimizer, trainable: list, lr: float, clip_norm: float) -> float:
    """One step of the diffusion objective: the denoising loss of a batch, its gradient, clipped
    to ``clip_norm``, an AdamW update at ``lr``; returns the loss."""
    for group in optimizer.param_groups:
        group["lr"] = lr
    policy.train()
    loss = policy.compute_loss(batch)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(trainable, clip_norm)
    optimizer.step()
    return float(loss.item())


class _Checkpoints:
    """A run folder's checkpoints: ``last.pt`` and, kept when a new one is written, the one
    before it as ``previous.pt``; only a checkpoint of the same run key is resumed."""

    def __init__(self, out_dir: Path, key: str):
        self.out_dir, self.key = out_dir, key
        self.last, self.previous = out_dir / CHECKPOINT, out_dir / PREVIOUS_CHECKPOINT
        self._last_readable = True  # False after resuming from previous.pt: keep it until last.pt is rewritten

    def restore(self, policy: FMTPolicy, ema: EMA, optimizer, device: str) -> tuple[int, dict]:
        """Load the newest readable checkpoint into the model, EMA, optimizer and torch's RNG;
        (step, history), (0, empty) without one. ValueError for a checkpoint of another run."""
        found = read_checkpoint(self.out_dir, device)
        if found is None:
            return 0, _new_history()
        path, state = found
        self._last_readable = path == self.last
        if state["run_key"] != self.key:
            raise ValueError(f"{path}: a run on other data or settings (run key {state['run_key']}, "
                             f"this run {self.key}); delete it or train into another folder")
        policy.load_state_dict(state["model"])
        ema.model.load_state_dict(state["ema"])
        ema.step = state["ema_step"]
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"].cpu())  # loaded onto the training device with the rest
        if state.get("cuda_rng") is not None:  # the diffusion noise drawn on the GPU
            torch.cuda.set_rng_state(state["cuda_rng"].cpu(), device)
        return state["step"], json.loads(state["history"])

    def save(self, state: dict, history: dict) -> None:
        if self.last.exists() and self._last_readable:
            os.replace(self.last, self.previous)
        _save_state(self.last, {**state, "run_key": self.key})
        self._last_readable = True
        write_json_atomic(self.out_dir / "history.json", history)


def train(policy: FMTPolicy, train_set, spec: TrainSpec, out_dir: str | Path, *, val_set=None,
          resume: bool = True, progress: bool = True, stop_after: int | None = None, data_id: str = "") -> dict:
    """Train ``policy`` on ``train_set`` (a WindowDataset or FeatureWindowDataset: anything with
    ``len`` and ``batch(indices)``, a dict of batched tensors) for ``spec.steps`` steps;
    ``val_set`` meets the same contract.

    Args:
        out_dir: the run's folder (see the module docstring); with ``resume`` and a checkpoint
            there (:func:`read_checkpoint`: ``last.pt``, or ``previous.pt`` if that is torn),
            training continues from it, if it was trained on the same config, spec, data
            (:func:`run_key`); otherwise ValueError, so no other run is overwritten.
        data_id: identifies the training data in the run key (``RecordingStore.fingerprint()``).
        val_set: validation windows, evaluated with the EMA weights every ``val_every`` steps.
        stop_after: stop (with a checkpoint) after this many steps of this call, as an
            interruption would; for tests and time-boxed runs.

    Returns:
        The history: ``step``, ``loss``, ``lr`` per step; ``val_step``, ``val_loss``; ``seconds``.
    """
    from tqdm.auto import tqdm

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    # The device the run is keyed on (run_key): a run resumes only on the kind of device it began on.
    spec = replace(spec, device=resolve_device(spec.device))
    device = spec.device
    policy.to(device).train()
    trainable = [p for p in policy.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(trainable, lr=spec.lr, betas=spec.betas, weight_decay=spec.weight_decay)
    ema = EMA(policy, spec.ema_power, spec.ema_max_decay)
    torch.manual_seed(spec.seed)
    checkpoints = _Checkpoints(out_dir, run_key(policy, train_set, spec, data_id))
    step, history = checkpoints.restore(policy, ema, optimizer, device) if resume else (0, _new_history())
    # Resumed, the batches skip what was already used.
    batches = _endless_batches(train_set, spec.batch_size, spec.seed,
                               *divmod(step, max(1, len(train_set) // spec.batch_size)))
    started, ran = time.perf_counter(), 0
    bar = tqdm(total=spec.steps, initial=step, disable=not progress, desc="training", unit="step", mininterval=1.0)
    while step < spec.steps and (stop_after is None or ran < stop_after):
        lr = spec.lr * lr_factor(step, spec.warmup_steps, spec.steps)
        loss = _optimizer_step(policy, _to(next(batches), device), optimizer, trainable, lr, spec.grad_clip_norm)
        ema.update(policy)
        for key, value in (("step", step), ("loss", loss), ("lr", lr)):
            history[key].append(value)
        step += 1
        ran += 1
        bar.update(1)
        if val_set is not None and len(val_set) and (step % spec.val_every == 0 or step == spec.steps):
            history["val_step"].append(step)
            history["val_loss"].append(_validate(ema.model, val_set, spec.batch_size, device, spec.seed))
        if step % spec.checkpoint_every == 0 or step == spec.steps:
            history["seconds"] += time.perf_counter() - started
            started = time.perf_counter()
            checkpoints.save(_checkpoint(policy, ema, optimizer, step, history, spec), history)
    bar.close()
    history["seconds"] += time.perf_counter() - started
    checkpoints.save(_checkpoint(policy, ema, optimizer, step, history, spec), history)
    if step >= spec.steps:
        save_policy(ema.model, out_dir / "policy")
    return history
