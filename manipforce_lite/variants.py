"""The paper's model variants (FMT, the RGB-only baseline, the ablations, the F/T-rate sweep)
and one function that trains any of them on a training store, shared by notebooks 06-07 and
``manipforce-lite train``."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import torch

from .hardware import FT_NATIVE_RATE_HZ
from .model import FeatureWindowDataset, FMTConfig, FMTPolicy, copy_image_encoder, load_policy
from .recording import RecordingStore
from .train import TrainSpec, checkpoint_key, resolve_device, run_key, train
from .windowing import EpisodeArrays, Normalizer, OversampledWindows, WindowDataset, event_spans, split_episodes

__all__ = ["VARIANTS", "RATE_VARIANTS_HZ", "ACTION_SOURCES", "TABLE_I_VARIANTS", "variant_config", "load_episodes",
           "image_size_overrides", "model_overrides", "train_variant"]

# Switches on FMTConfig: Table I (fmt, rgb_only, and the rgb_proprio check), Fig. 7 (the ablations),
# Fig. 8 (the F/T rates).
VARIANTS: dict[str, dict] = {
    "fmt": {},
    "rgb_only": {"use_ft": False},
    "rgb_proprio": {"use_ft": False, "use_proprio": True},
    "no_embeddings": {"use_embeddings": False},
    "no_cross_attention": {"use_cross_attention": False},
    "ft_30hz": {"ft_rate_hz": 30.0},
    "ft_60hz": {"ft_rate_hz": 60.0},
    "ft_120hz": {"ft_rate_hz": 120.0},
}

# Fig. 8's variants and their F/T rates (those of VARIANTS that set one); FMT is the native-rate point.
RATE_VARIANTS_HZ: dict[str, float] = {**{name: switches["ft_rate_hz"] for name, switches in VARIANTS.items()
                                         if "ft_rate_hz" in switches}, "fmt": FT_NATIVE_RATE_HZ}

# Which stream of a training episode becomes the action: the paper's deltas of the tracked TCP,
# or the deltas of the target the demonstrator commanded (recorded only in simulation), or that
# target anchored on the tracked TCP at each chunk's start (windowing.anchored_chunk; its widths
# are the commanded deltas').
ACTION_SOURCES = {"tracked": "action", "commanded": "target_action", "anchored": "target_action"}


# The trained methods of Table I: FMT, the paper's RGB-only baseline, and the skeptic's check
# (RGB plus the tracked TCP pose: is it force, or state the camera misses, that helps?).
TABLE_I_VARIANTS = ("fmt", "rgb_only", "rgb_proprio")


def variant_config(variant: str, preset: str = "lite", **overrides) -> FMTConfig:
    """The FMTConfig of ``variant`` (a key of VARIANTS) on ``preset``."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; choose one of {sorted(VARIANTS)}")
    return FMTConfig.preset(preset, **{**VARIANTS[variant], **overrides})


def load_episodes(store: RecordingStore, actions: str = "commanded") -> list[EpisodeArrays]:
    """Every episode of a training store, with actions from ``actions`` (a key of ACTION_SOURCES)."""
    if actions not in ACTION_SOURCES:
        raise ValueError(f"actions must be one of {sorted(ACTION_SOURCES)}, got {actions!r}")
    return [EpisodeArrays.from_store(store, i, actions=ACTION_SOURCES[actions], targets=actions == "anchored")
            for i in range(len(store))]


def image_size_overrides(image_px: int, preset: str = "lite") -> dict:
    """FMTConfig overrides for wrist images of ``image_px``: the lite model takes one image token
    per 16 x 16 pixels (DINOv2's grid follows from its patch size)."""
    return {"image_px": image_px, "lite_grid": max(image_px // 16, 1)} if preset == "lite" else {"image_px": image_px}


def model_overrides(wrist_px: int, ft_window_s: float | None = None) -> dict:
    """FMTConfig overrides for policies on wrist images of ``wrist_px``: the lite model's token
    grid for that size, and the F/T window (s; None: the paper's, the frames' span). The window
    comes as data (a task's ``Task.ft_window_s``, a grid spec's, a user's), so the model and its
    training never need the simulator (``runner.task_model`` looks a simulated task's up)."""
    overrides = image_size_overrides(wrist_px)
    return overrides if ft_window_s is None else {**overrides, "ft_window_s": ft_window_s}


def train_variant(store: RecordingStore, variant: str, out_dir: str | Path, spec: TrainSpec, *,
                  preset: str = "lite", actions: str = "commanded", val_fraction: float = 0.1,
                  fresh_if_changed: bool = False, progress: bool = True, image_encoder_from: str | Path | None = None,
                  fine_tune_encoder: bool = False, n_shifted_copies: int = 3, action_quantile: float = 0.0,
                  action_mu: float = 0.0, event_repeats: int = 0, event_lead_s: float = 1.0,
                  **config_overrides) -> tuple[FMTPolicy, dict]:
    """Train ``variant`` on ``store`` into ``out_dir`` (resuming a run there with the same data
    and settings); returns the EMA policy and the history.

    The episodes are split into training and validation by ``split_episodes(val_fraction,
    spec.seed)``; the normalizer is fitted on the training episodes (its action range between the
    ``action_quantile`` quantiles, its actions companded with ``action_mu``:
    :class:`~manipforce_lite.windowing.Normalizer`). ``event_repeats``: each training window from
    ``event_lead_s`` before an episode's decisive event to the end of its answer (the events of
    ``store.meta``) drawn that many extra times, at the same number of steps
    (:class:`~manipforce_lite.windowing.OversampledWindows`). ``fresh_if_changed``
    deletes a run in ``out_dir`` trained on other data or settings (otherwise: ValueError).

    ``image_encoder_from``: a policy folder (e.g. the task's RGB-only policy) whose image encoder
    this variant keeps frozen; the encoder's features of every frame (and of
    ``n_shifted_copies`` shifted copies, the augmentation) are computed once, and training runs
    the F/T encoder, the fusion and the head only (``model.feature_cache``). The saved policy
    holds the encoder, so it runs on images as any other. ``fine_tune_encoder``: the encoder
    starts from those weights and trains with the rest, end to end, on images (no cache).
    """
    episodes = load_episodes(store, actions)
    if fine_tune_encoder and image_encoder_from is None:
        raise ValueError("fine_tune_encoder needs image_encoder_from, the policy whose encoder it starts from")
    frozen = image_encoder_from is not None and not fine_tune_encoder
    config_overrides = {**config_overrides, **({"freeze_backbone": True} if frozen else {}),
                        **({"action_frame": "anchored"} if actions == "anchored" else {})}
    config = variant_config(variant, preset, **config_overrides)
    train_ids, val_ids = split_episodes(len(episodes), val_fraction, spec.seed)
    normalizer = Normalizer.fit([episodes[i] for i in train_ids], action_quantile, action_mu, config.window_spec())
    torch.manual_seed(spec.seed)
    policy = FMTPolicy(config, normalizer)
    data_id = f"{store.fingerprint()}:{actions}:{sorted(train_ids)}" + \
        (f":action quantile {action_quantile}" if action_quantile else "") + (f":action mu {action_mu}" if action_mu else "")
    if image_encoder_from is not None:
        copy_image_encoder(policy, load_policy(image_encoder_from))
        data_id += f":encoder {_weights_digest(policy.image_encoder)}" + \
            (":fine-tuned" if fine_tune_encoder else f":copies {n_shifted_copies}")
    policy.to(resolve_device(spec.device))  # the frozen encoder's features are cached on the training device

    def windows(ids, training):
        data = WindowDataset([episodes[i] for i in ids], config.window_spec(), normalizer, image_px=config.image_px,
                             train=training)
        if not frozen:
            return data
        return FeatureWindowDataset(data, policy.image_encoder, n_shifted_copies=n_shifted_copies, seed=spec.seed)

    train_set = windows(train_ids, True)
    if event_repeats:
        train_set = OversampledWindows(train_set, event_spans([store.meta(i) for i in train_ids], event_lead_s), event_repeats)
        data_id += f":event repeats {event_repeats} lead {event_lead_s}"
    if fresh_if_changed and checkpoint_key(out_dir) not in (None, run_key(policy, train_set, spec, data_id)):
        shutil.rmtree(out_dir)
    history = train(policy, train_set, spec, out_dir, val_set=windows(val_ids, False) if val_ids else None,
                    progress=progress, data_id=data_id)
    return load_policy(Path(out_dir) / "policy"), history


def _weights_digest(module: torch.nn.Module) -> str:
    """A short hash of a module's weights: which encoder a run was trained on."""
    digest = hashlib.sha256()
    for name, tensor in sorted(module.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:12]
