"""FMTPolicy: normalizer + encoders + fusion + diffusion head, in real units at the edges."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..files import DIR_MODE, FILE_MODE, write_json_atomic
from ..provenance import sha256_file
from ..windowing import Normalizer
from .config import FMTConfig
from .encoders import FTEncoder, PoseEncoder, build_image_encoder
from .fusion import Fusion
from .head import DiffusionHead

__all__ = ["FMTPolicy", "CAMERAS", "save_policy", "load_policy", "copy_image_encoder"]

CAMERAS = ("cam_wide", "cam_close")
WEIGHTS_FILE, LEGACY_WEIGHTS_FILE = "model.safetensors", "weights.pt"
WEIGHTS_DIGEST_KEY = "weights_sha256"  # in config.json, beside the FMTConfig fields
NORMALIZER_FIELDS = ("action_offset", "action_scale", "ft_mean", "ft_std", "pose_mean", "pose_std")
# The action compander's (windowing.Normalizer.action_mu): kept in normalizer.json only, so the
# weights of policies saved before it existed still load.
COMPANDER_FIELDS = ("action_center", "action_half", "action_mu")


class FMTPolicy(nn.Module):
    """The Frequency-Aware Multimodal Transformer with its diffusion policy head.

    Observations are dicts of tensors: ``cam_wide``/``cam_close`` (B, T_img, 3, S, S) in [0, 1],
    ``ft`` (B, T_ft, 6) with, under ``mask_ft_padding``, ``ft_is_pad`` (B, T_ft) bool and, with
    ``use_proprio``, ``pose`` (B, T_img, 9). :meth:`compute_loss` takes a batch of :class:`~manipforce_lite.
    windowing.WindowDataset` (F/T and actions normalized by the same normalizer);
    :meth:`predict_action` takes F/T in newtons and newton-metres and returns (B, H, 10) actions
    in real units. Building it never needs CUDA; ``.to(device)`` moves it anywhere.
    """

    def __init__(self, config: FMTConfig, normalizer: Normalizer):
        super().__init__()
        from diffusers import DDIMScheduler

        self.config = config
        self.image_encoder = build_image_encoder(config)
        self.ft_encoder = FTEncoder(config) if config.use_ft else None
        self.pose_encoder = PoseEncoder(config) if config.use_proprio else None
        self.fusion = Fusion(config)
        self.head = DiffusionHead(config)
        for name in NORMALIZER_FIELDS[:4] + (NORMALIZER_FIELDS[4:] if config.use_proprio else ()):
            self.register_buffer(name, torch.as_tensor(np.asarray(getattr(normalizer, name)), dtype=torch.float32))
        for name in COMPANDER_FIELDS:
            self.register_buffer(name, torch.as_tensor(np.asarray(getattr(normalizer, name)), dtype=torch.float32),
                                 persistent=False)
        self.scheduler = DDIMScheduler(num_train_timesteps=config.num_train_timesteps, beta_schedule="squaredcos_cap_v2",
                                       prediction_type="epsilon", clip_sample=True, set_alpha_to_one=True, steps_offset=0)

    # --- observation -> tokens ---
    def check_observation(self, obs: dict) -> None:
        """ValueError naming the config's and the batch's sizes when they disagree."""
        c = self.config
        if "image_features" in obs:
            self._check_image_features(tuple(obs["image_features"].shape))
        else:
            for camera in CAMERAS[:c.n_cameras]:
                if camera not in obs:
                    raise ValueError(f"observation has no {camera!r} images")
                shape = tuple(obs[camera].shape)
                if len(shape) != 5 or shape[1:] != (c.n_obs_frames, 3, c.image_px, c.image_px):
                    raise ValueError(f"{camera}: batch images are {shape}, the config expects "
                                     f"(B, {c.n_obs_frames}, 3, {c.image_px}, {c.image_px}) (image_px={c.image_px})")
        if c.use_ft:
            shape = tuple(obs["ft"].shape) if "ft" in obs else None
            if shape is None or len(shape) != 3 or shape[1:] != (c.n_ft, c.ft_channels):
                raise ValueError(f"ft: batch has shape {shape}, the config expects (B, {c.n_ft}, {c.ft_channels}) "
                                 f"(T_ft = {c.n_ft} at ft_rate_hz={c.ft_rate_hz})")
        if c.use_proprio:
            shape = tuple(obs["pose"].shape) if "pose" in obs else None
            if shape is None or shape[1:] != (c.n_obs_frames, 9):
                raise ValueError(f"pose: batch has shape {shape}, the config expects (B, {c.n_obs_frames}, 9) "
                                 f"(use_proprio: the tracked TCP pose of each observed frame)")

    def _check_image_features(self, shape: tuple) -> None:
        c = self.config
        if not c.freeze_backbone:
            raise ValueError("image_features stand for images only with a frozen backbone (freeze_backbone=True)")
        expected = (c.n_cameras, c.n_obs_frames, c.n_image_tokens, self.image_encoder.feature_width)
        if len(shape) != 5 or shape[1:] != expected:
            raise ValueError(f"image_features: batch has shape {shape}, the config expects "
                             f"(B, {', '.join(map(str, expected))})")

    def observation_tokens(self, obs: dict, *, return_attention: bool = False):
        """(B, N_obs, d) observation tokens; F/T and pose in ``obs`` must already be normalized.
        With a frozen backbone, ``obs["image_features"]`` (B, cameras, T_img, L, F), the
        backbone's :meth:`features` of the images computed beforehand, may replace the images."""
        self.check_observation(obs)
        c = self.config
        if "image_features" in obs:
            B = obs["image_features"].shape[0]
            features = obs["image_features"].float().flatten(0, 2)
        else:
            images = torch.stack([obs[camera] for camera in CAMERAS[:c.n_cameras]], dim=1)  # B, cams, T, 3, S, S
            B = images.shape[0]
            # Every image of the batch through the backbone at once (both cameras, all frames).
            features = self.image_encoder.features(images.flatten(0, 2))
        tokens = self.image_encoder.from_features(features).reshape(B, c.n_cameras, c.n_obs_frames, c.n_image_tokens, -1)
        ft_tokens = self.ft_encoder(self._masked_ft(obs)) if c.use_ft else None
        pose_tokens = self.pose_encoder(obs["pose"]) if c.use_proprio else None
        return self.fusion(tokens, ft_tokens, pose_tokens=pose_tokens, return_attention=return_attention)

    def _masked_ft(self, obs: dict) -> torch.Tensor:
        """The normalized F/T window, its padded samples zeroed where ``mask_ft_padding`` is set."""
        ft = obs["ft"]
        if not self.config.mask_ft_padding:
            return ft
        pad = obs.get("ft_is_pad")
        if pad is None:
            raise ValueError("ft_is_pad: the config masks F/T padding (mask_ft_padding), the observation has no "
                             f"(B, {self.config.n_ft}) padding mask")
        if tuple(pad.shape) != tuple(ft.shape[:2]):
            raise ValueError(f"ft_is_pad: batch has shape {tuple(pad.shape)}, the F/T window {tuple(ft.shape)} "
                             f"needs {tuple(ft.shape[:2])}")
        return ft.masked_fill(pad.to(device=ft.device, dtype=torch.bool)[..., None], 0.0)

    # --- training ---
    def compute_loss(self, batch: dict) -> torch.Tensor:
        """Denoising loss on a normalized batch: MSE between true and predicted noise, over the
        action steps that are not padding."""
        actions = batch["action"]
        observation = self.observation_tokens(batch)
        noise = torch.randn_like(actions)
        t = torch.randint(0, self.config.num_train_timesteps, (actions.shape[0],), device=actions.device)
        noisy = self.scheduler.add_noise(actions, noise, t)
        error = (self.head(noisy, t, observation) - noise) ** 2
        keep = (~batch["action_is_pad"]).float()[..., None] if "action_is_pad" in batch else torch.ones_like(error[..., :1])
        return (error * keep).sum() / (keep.sum() * error.shape[-1]).clamp(min=1.0)

    # --- inference ---
    def normalize_ft(self, ft: torch.Tensor) -> torch.Tensor:
        return (ft - self.ft_mean) / self.ft_std

    @torch.no_grad()
    def predict_action(self, obs: dict, generator: torch.Generator | None = None,
                       noise: torch.Tensor | None = None) -> torch.Tensor:
        """(B, H, 10) actions in real units (metres, rotation_6d, gripper width) by DDIM sampling
        with ``num_inference_steps`` steps. ``obs['ft']`` is in N and Nm, ``obs['pose']`` in m and
        rotation_6d. ``noise``: the (B, H, 10) sample DDIM starts from (default: drawn from
        ``generator``; the sampling itself is deterministic), so each of a batch's samples can
        come from its own generator. A NaN or infinite input (one would turn the whole chunk
        into NaN) is a ValueError naming the input and the index of its first such value, and so
        are images that are not floats in [0, 1] (uint8 pixels, or 0-255 as floats); F/T, pose
        and features of another float type (float64 from numpy) are cast to the policy's."""
        for name in (*CAMERAS, "image_features", "ft", "pose"):
            if name in obs:
                _check_finite(name, obs[name])
        for camera in CAMERAS:
            if camera in obs:
                _check_unit_range(camera, obs[camera])
        dtype = self.ft_mean.dtype
        obs = {k: v.to(dtype) if torch.is_tensor(v) and v.is_floating_point() and v.dtype != dtype else v
               for k, v in obs.items()}
        if self.config.use_ft:
            obs["ft"] = self.normalize_ft(obs["ft"])
        if self.config.use_proprio:
            obs["pose"] = (obs["pose"] - self.pose_mean) / self.pose_std
        observation = self.observation_tokens(obs)
        B = observation.shape[0]
        shape = (B, self.config.horizon, self.config.action_dim)
        if noise is None:  # drawn where the generator lives (the CPU's by default), so every device starts alike
            x = torch.randn(shape, generator=generator, device=generator.device if generator is not None else "cpu",
                            dtype=observation.dtype).to(observation.device)
        elif tuple(noise.shape) != shape:
            raise ValueError(f"noise is {tuple(noise.shape)}, the batch's actions {shape}")
        else:
            x = noise.to(device=observation.device, dtype=observation.dtype)
        cache = self.head.prepare(observation)  # the observation's keys/values, once per chunk
        self.scheduler.set_timesteps(self.config.num_inference_steps)
        for t in self.scheduler.timesteps:
            eps = self.head(x, t.expand(B).to(observation.device), cache=cache)
            x = self.scheduler.step(eps, t, x, generator=generator).prev_sample
        return self.unnormalize_actions(x)

    def unnormalize_actions(self, x: torch.Tensor) -> torch.Tensor:
        """(..., 10) normalized actions in real units: the min-max map inverted, then the
        compander's where the normalizer has one (windowing.Normalizer.unnormalize_action)."""
        v = x * self.action_scale + self.action_offset
        mu = float(self.action_mu)
        if mu <= 0:
            return v
        return self.action_center + self.action_half * torch.sign(v) * torch.expm1(v.abs() * math.log1p(mu)) / mu

    def parameter_counts(self) -> dict[str, dict[str, int]]:
        """Parameters per block: trainable and frozen."""
        blocks = {"image_encoder": self.image_encoder, "ft_encoder": self.ft_encoder, "pose_encoder": self.pose_encoder,
                  "fusion": self.fusion, "head": self.head}
        out = {}
        for name, block in blocks.items():
            params = list(block.parameters()) if block is not None else []
            out[name] = {"trainable": sum(p.numel() for p in params if p.requires_grad),
                         "frozen": sum(p.numel() for p in params if not p.requires_grad)}
        return out


def _check_finite(name: str, values: torch.Tensor) -> None:
    if values.is_floating_point():
        bad = ~torch.isfinite(values)
        if bad.any():
            index = tuple(int(i) for i in bad.nonzero()[0])
            raise ValueError(f"{name}: {values[index].item()} at index {index} of a batch of shape "
                             f"{tuple(values.shape)}; the policy's inputs must be finite")


def _check_unit_range(name: str, images: torch.Tensor) -> None:
    if not images.is_floating_point():
        raise ValueError(f"{name}: {images.dtype} images; the policy takes floats in [0, 1] (uint8 pixels / 255)")
    low, high = float(images.min()), float(images.max())
    if low < 0.0 or high > 1.0:
        raise ValueError(f"{name}: values {low:.4g} to {high:.4g}; the policy takes images in [0, 1] "
                         f"(pixels 0-255 divided by 255)")


def save_policy(policy: FMTPolicy, folder) -> None:
    """Write ``config.json`` (the config, and the sha256 of the weights as ``weights_sha256``),
    ``normalizer.json`` and ``model.safetensors`` (the weights, which load without unpickling
    anything) into ``folder``, atomically (a new folder is built beside it and renamed over the
    old one), readable as the user's umask allows."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}."))
    try:
        os.chmod(tmp, DIR_MODE)
        from safetensors.torch import save_model

        save_model(policy, str(tmp / WEIGHTS_FILE))
        os.chmod(tmp / WEIGHTS_FILE, FILE_MODE)  # safetensors writes it 0600
        write_json_atomic(tmp / "config.json", {**json.loads(policy.config.to_json()),
                                                WEIGHTS_DIGEST_KEY: sha256_file(tmp / WEIGHTS_FILE)})
        normalizer = Normalizer(**{k: getattr(policy, k).cpu().double().numpy() for k in NORMALIZER_FIELDS
                                   if hasattr(policy, k)},
                                **{k: getattr(policy, k).cpu().double().numpy() for k in COMPANDER_FIELDS[:2]},
                                action_mu=float(policy.action_mu))
        normalizer.save(tmp / "normalizer.json")
        if folder.exists():
            old = folder.with_name(f".{folder.name}.old")
            os.replace(folder, old)
            os.replace(tmp, folder)
            shutil.rmtree(old)
        else:
            os.replace(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def load_policy(folder, map_location: str = "cpu") -> FMTPolicy:
    """The policy saved by :func:`save_policy`; a folder of an earlier version of the kit, with
    ``weights.pt`` instead of ``model.safetensors`` or without the weights' sha256, loads too
    (``weights_only=True``). Every error names the file: an unreadable config or normalizer,
    weights cut short or of another model, weights whose sha256 is not the one the config holds."""
    folder = Path(folder)
    path = folder / "config.json"
    try:
        values = json.loads(path.read_text())
        digest = values.pop(WEIGHTS_DIGEST_KEY, None)
        config = FMTConfig.from_json(json.dumps(values))
    except (OSError, ValueError, TypeError) as error:  # JSONDecodeError is a ValueError
        raise ValueError(f"{path}: not a policy's config ({error})") from None
    if config.dinov2_weights:  # the saved weights already hold the backbone
        config = dataclasses.replace(config, dinov2_weights=None)
    path = folder / "normalizer.json"
    try:
        normalizer = Normalizer.load(path)
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as error:
        raise ValueError(f"{path}: not a policy's normalizer ({type(error).__name__}: {error})") from None
    policy = FMTPolicy(config, normalizer)
    weights, legacy = folder / WEIGHTS_FILE, folder / LEGACY_WEIGHTS_FILE
    if weights.exists():
        from safetensors.torch import load_model

        found = sha256_file(weights)
        if digest is not None and found != digest:
            raise ValueError(f"{weights}: sha256 {found[:16]}... is not the {digest[:16]}... that {folder / 'config.json'} "
                             f"holds: the weights were changed or damaged after they were saved")
        try:
            load_model(policy, str(weights), device=map_location)
        except Exception as error:  # noqa: BLE001 (safetensors' own error types: a header cut short, other shapes)
            raise ValueError(f"{weights}: cannot load the weights ({type(error).__name__}: {error})") from None
    elif legacy.exists():
        try:
            policy.load_state_dict(torch.load(legacy, map_location=map_location, weights_only=True))
        except Exception as error:  # noqa: BLE001 (a torn pickle raises any of several types)
            raise ValueError(f"{legacy}: cannot load the weights ({type(error).__name__}: {error})") from None
    else:
        raise FileNotFoundError(f"{folder}: no {WEIGHTS_FILE} (nor {LEGACY_WEIGHTS_FILE}) to load the policy's weights from")
    return policy.to(map_location)


def copy_image_encoder(policy: FMTPolicy, source: FMTPolicy) -> None:
    """Give ``policy`` the image encoder of ``source`` (e.g. the task's RGB-only policy), to keep
    frozen (``policy.config.freeze_backbone``): every variant trained on it sees the images
    through the same features, as the paper's variants all see them through DINOv2. ValueError
    when the two encoders differ in kind or size."""
    keys = ("image_encoder", "image_px", "lite_grid", "patch_px", "d_model")
    mine, theirs = ({k: getattr(p.config, k) for k in keys} for p in (policy, source))
    if mine != theirs:
        raise ValueError(f"the source's image encoder does not fit: {theirs} against this policy's {mine}")
    policy.image_encoder.load_state_dict(source.image_encoder.state_dict())
