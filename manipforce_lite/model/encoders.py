"""Tokenizers: images to L tokens each (a small CNN, or DINOv2-B), F/T windows to T_ft tokens."""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from .config import FMTConfig

__all__ = ["LiteImageEncoder", "Dinov2ImageEncoder", "FTEncoder", "PoseEncoder", "build_image_encoder",
           "resample_patch_embedding"]


class LiteImageEncoder(nn.Module):
    """(B, 3, S, S) in [0, 1] -> (B, L, d): four strided conv blocks, then adaptive pooling to an
    ``lite_grid`` x ``lite_grid`` map (6 x 6 = 36 tokens at 96 px), trained end to end, or
    frozen whole with ``freeze_backbone`` (weights from another policy: ``copy_image_encoder``).

    Every image encoder splits into :meth:`features` (what a frozen backbone computes, the same
    every time, so it can be computed once per store: ``model.feature_cache``) and
    :meth:`from_features` (what trains on top of it; here nothing).
    """

    def __init__(self, config: FMTConfig):
        super().__init__()
        self.config = config
        widths = [3, 16, 32, 64, config.d_model]
        layers = []
        for c_in, c_out in zip(widths[:-1], widths[1:]):
            layers += [nn.Conv2d(c_in, c_out, 3, stride=2, padding=1), nn.GroupNorm(8, c_out), nn.GELU()]
        self.net = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d(config.lite_grid)
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1), persistent=False)
        if config.freeze_backbone:
            self.requires_grad_(False)

    @property
    def feature_width(self) -> int:
        return self.config.d_model

    def features(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, S, S) -> (B, L, d)."""
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.config.freeze_backbone):
            x = self.pool(self.net((images - self.mean) / self.std))
        return x.flatten(2).transpose(1, 2)

    def from_features(self, features: torch.Tensor) -> torch.Tensor:
        return features

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.from_features(self.features(images))


def resample_patch_embedding(weight: torch.Tensor, patch_px: int) -> torch.Tensor:
    """A (d, 3, p, p) patch-embedding kernel resampled to patch_px: bilinear resampling, scaled by
    the area ratio so that a smooth patch gives about the same response as before."""
    p = weight.shape[-1]
    if p == patch_px:
        return weight
    resized = F.interpolate(weight, size=(patch_px, patch_px), mode="bilinear", align_corners=False)
    return resized * (p * p) / (patch_px * patch_px)


class Dinov2ImageEncoder(nn.Module):
    """DINOv2-B from ``transformers`` at ``image_px`` with ``patch_px`` patches: (B, 3, S, S) ->
    (B, L, d) patch tokens (CLS dropped), projected to d_model (:meth:`features`: the backbone's
    tokens; :meth:`from_features`: the projection, trained even with ``freeze_backbone``).

    Weights come from ``config.dinov2_weights`` (a local folder saved by ``save_pretrained`` or a
    ``.safetensors``/``.bin`` state dict) when given: the 14-px patch embedding is resampled to
    ``patch_px`` and the position embeddings are interpolated to the new grid, as the paper's code
    does. Without weights it builds DINOv2-B with random weights. It never touches the network.
    """

    def __init__(self, config: FMTConfig, backbone_config=None):
        super().__init__()
        from transformers import Dinov2Config, Dinov2Model

        self.config = config
        hf = backbone_config or Dinov2Config(image_size=config.image_px, patch_size=config.patch_px,
                                             hidden_size=768, num_hidden_layers=12, num_attention_heads=12)
        self.backbone = Dinov2Model(hf)
        if config.dinov2_weights:
            self.load_weights(config.dinov2_weights)
        self.project = nn.Linear(hf.hidden_size, config.d_model)
        if config.freeze_backbone:
            self.backbone.requires_grad_(False)
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1), persistent=False)

    def load_weights(self, source: str | Path) -> None:
        """Load DINOv2 weights from a local folder or state-dict file, adapting patch size and grid."""
        source = Path(source)
        if source.is_dir():
            from transformers import Dinov2Model

            state = Dinov2Model.from_pretrained(str(source), local_files_only=True).state_dict()
        elif source.suffix == ".safetensors":
            from safetensors.torch import load_file

            state = load_file(str(source))
        else:
            state = torch.load(source, map_location="cpu", weights_only=True)
        state = {k.removeprefix("dinov2."): v for k, v in state.items()}
        key = "embeddings.patch_embeddings.projection.weight"
        if key not in state:
            raise ValueError(f"{source}: no DINOv2 patch embedding ({key}) in the weights")
        state[key] = resample_patch_embedding(state[key], self.backbone.config.patch_size)
        pos_key = "embeddings.position_embeddings"
        own = self.backbone.state_dict()[pos_key]
        if state[pos_key].shape != own.shape:
            cls_token, grid = state[pos_key][:, :1], state[pos_key][:, 1:]
            side, new_side = int(round(grid.shape[1] ** 0.5)), int(round((own.shape[1] - 1) ** 0.5))
            grid = grid.reshape(1, side, side, -1).permute(0, 3, 1, 2)
            grid = F.interpolate(grid, size=(new_side, new_side), mode="bicubic", align_corners=False)
            state[pos_key] = torch.cat([cls_token, grid.permute(0, 2, 3, 1).reshape(1, new_side * new_side, -1)], dim=1)
        missing, unexpected = self.backbone.load_state_dict(state, strict=False)
        missing = [k for k in missing if "mask_token" not in k]
        if missing or unexpected:
            raise ValueError(f"{source}: weights do not fit DINOv2 (missing {missing[:3]}, unexpected {unexpected[:3]})")

    def train(self, mode: bool = True):
        super().train(mode)
        if self.config.freeze_backbone:
            self.backbone.eval()  # frozen: no dropout, fixed statistics
        return self

    @property
    def feature_width(self) -> int:
        return self.backbone.config.hidden_size

    def features(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, S, S) -> (B, L, 768): the backbone's patch tokens."""
        x = (images - self.mean) / self.std
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.config.freeze_backbone):
            return self.backbone(pixel_values=x).last_hidden_state[:, 1:]

    def from_features(self, features: torch.Tensor) -> torch.Tensor:
        """(B, L, 768) -> (B, L, d): the trained projection."""
        return self.project(features)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.from_features(self.features(images))


def build_image_encoder(config: FMTConfig) -> nn.Module:
    return LiteImageEncoder(config) if config.image_encoder == "lite" else Dinov2ImageEncoder(config)


class FTEncoder(nn.Module):
    """(B, T_ft, 6) -> (B, T_tok, d): a 1-D convolution over time (kernel 3, to d channels),
    normalization and GELU, plus a linear map of each raw sample as a residual, so a single
    sample's value survives the temporal smoothing. With ``config.ft_patch`` p > 1 the same on
    patches: T_tok = ceil(T_ft / p) tokens, the window padded at its oldest end by repeating its
    first sample, the convolution's kernel and stride p, the residual a linear map of the
    patch's p raw samples."""

    def __init__(self, config: FMTConfig):
        super().__init__()
        self.patch = config.ft_patch
        if self.patch == 1:
            self.conv = nn.Conv1d(config.ft_channels, config.d_model, kernel_size=3, padding=1)
        else:
            self.conv = nn.Conv1d(config.ft_channels, config.d_model, kernel_size=self.patch, stride=self.patch)
        self.norm = nn.LayerNorm(config.d_model)
        self.residual = nn.Linear(config.ft_channels * self.patch, config.d_model)

    def forward(self, ft: torch.Tensor) -> torch.Tensor:
        pad = -ft.shape[1] % self.patch
        if pad:
            ft = torch.cat([ft[:, :1].expand(-1, pad, -1), ft], dim=1)
        x = self.conv(ft.transpose(1, 2)).transpose(1, 2)
        B, T, C = ft.shape
        return F.gelu(self.norm(x)) + self.residual(ft.reshape(B, T // self.patch, self.patch * C))


class PoseEncoder(nn.Module):
    """(B, T_img, 9) normalized tracked poses -> (B, T_img, d): a two-layer MLP per frame."""

    def __init__(self, config: FMTConfig):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(9, config.d_model), nn.GELU(), nn.Linear(config.d_model, config.d_model))

    def forward(self, pose: torch.Tensor) -> torch.Tensor:
        return self.net(pose)
