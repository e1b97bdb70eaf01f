"""The FMT configuration: one dataclass, two presets (``paper``, ``lite``), the ablations as switches."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

from ..hardware import FT_NATIVE_RATE_HZ

__all__ = ["FMTConfig"]


@dataclass(frozen=True)
class FMTConfig:
    """Sizes and switches of the Frequency-Aware Multimodal Transformer and its diffusion head.

    Attributes:
        image_encoder: "lite" (a small CNN trained end to end) or "dinov2" (DINOv2-B, frozen).
        image_px: square input size (the paper: 256; lite: 64, what every profile records).
        lite_grid: the lite CNN's token grid side (4 at 64 px: L = 16; one token per 16 x 16 pixels).
        patch_px: DINOv2 patch size (the paper's L = 256 at 256 px: DINOv2's 14-px patch embedding resampled to 16).
        dinov2_weights: a local folder or file with DINOv2 weights; None: random weights.
        freeze_backbone: keep the image backbone's weights fixed (the official code freezes DINOv2; the
            lite CNN freezes whole, e.g. with the weights of another policy of the task, see
            ``model.copy_image_encoder``). A frozen backbone's features of a store can be
            computed once and cached for training (``model.FeatureWindowDataset``).
        n_cameras, n_obs_frames: cameras (wide, close) and T_img.
        ft_rate_hz: F/T rate of the windows (30/60/120/200); T_ft = round(r / 30) + 1 for T_img = 2.
        ft_window_s: the F/T window's span W (s); None: the observed frames' span (1/30 s for
            T_img = 2, the paper's). Longer: T_ft = round(r W) + 1, the F/T history before the
            frames too (windowing.WindowSpec).
        ft_antialias: below the sensor's rate, each F/T slot is the mean of the native samples
            over its 1/r (True, a boxcar low-pass) or the latest native sample (False: plain
            decimation); the same in training windows and at execution.
        ft_patch: F/T samples per token. 1, the paper's: a token per sample. p > 1: each p
            consecutive samples embedded as one token (the window padded at its oldest end by
            repeating its first sample), so a 0.5 s window at 200 Hz makes 26 tokens, not 101:
            a cheaper fusion and diffusion-head memory where long windows dominate the tokens.
        mask_ft_padding: read the window's ``ft_is_pad`` (B, T_ft) and set its padded samples
            (before the stream's first sample, across a gap, past its end) to 0 after
            normalization, the training mean, so a repeated value is never taken for a
            reading; observations must then carry the mask. False (the default, what every
            policy trained before the switch did): padded samples are used as they are.
        ft_channels: 6 (force, torque).
        d_model: token width d. n_heads: attention heads of the fusion. cross_attention_blocks: depth.
        decoder_layers, decoder_heads, dropout: the transformer diffusion head.
        horizon, action_dim: H and 10.
        action_frame: "delta" (the paper's: each action a step of the commanded target, accumulated
            onto it) or "anchored" (each the commanded target of its frame in the TCP frame measured
            when the chunk was planned, the press stated, not summed: ``windowing.anchored_chunk``).
        num_train_timesteps, num_inference_steps: DDIM (100 / 16 in the official code).
        use_ft: False is the RGB-only baseline (same backbone, image tokens only).
        use_proprio: add one token per observed frame from the tracked TCP pose (tracker frame,
            position + rotation_6d): with ``use_ft=False`` the ``rgb_proprio`` baseline, which
            asks whether the F/T carries more than the state a camera misses.
        use_embeddings: False drops spatial, frequency-aware and modality embeddings.
        use_cross_attention: False concatenates the tokens without cross-attention.
        freq_align_corners: resample the frequency embedding to the frames with the endpoints
            aligned to the frame times (True), or as the official code does (False).
    """

    image_encoder: str = "lite"
    image_px: int = 64
    lite_grid: int = 4
    patch_px: int = 16
    dinov2_weights: str | None = None
    freeze_backbone: bool = False
    n_cameras: int = 2
    n_obs_frames: int = 2
    image_rate_hz: float = 30.0
    ft_rate_hz: float = FT_NATIVE_RATE_HZ
    ft_window_s: float | None = None
    ft_antialias: bool = True
    ft_patch: int = 1
    mask_ft_padding: bool = False
    ft_channels: int = 6
    d_model: int = 128
    n_heads: int = 4
    cross_attention_blocks: int = 1
    decoder_layers: int = 4
    decoder_heads: int = 4
    dropout: float = 0.1
    horizon: int = 8
    action_dim: int = 10
    action_frame: str = "delta"
    num_train_timesteps: int = 100
    num_inference_steps: int = 16
    use_ft: bool = True
    use_proprio: bool = False
    use_embeddings: bool = True
    use_cross_attention: bool = True
    freq_align_corners: bool = True

    def __post_init__(self) -> None:
        if self.image_encoder not in ("lite", "dinov2"):
            raise ValueError(f"image_encoder must be 'lite' or 'dinov2', got {self.image_encoder!r}")
        if self.image_encoder == "dinov2" and self.image_px % self.patch_px:
            raise ValueError(f"image_px ({self.image_px}) must be a multiple of patch_px ({self.patch_px})")
        if self.ft_patch < 1:
            raise ValueError(f"ft_patch must be at least 1 (F/T samples per token), got {self.ft_patch}")
        if self.d_model % self.n_heads or self.d_model % self.decoder_heads:
            raise ValueError(f"d_model ({self.d_model}) must be divisible by the head counts")

    @classmethod
    def preset(cls, name: str, **overrides) -> "FMTConfig":
        """``paper``: the paper's sizes (DINOv2-B at 256 px, L = 256, d = 768) with its official
        code's decoder (7 layers, 8 heads);
        ``lite``: the same architecture small enough to train on a laptop CPU."""
        presets = {
            "lite": {},
            "paper": dict(image_encoder="dinov2", image_px=256, patch_px=16, freeze_backbone=True, d_model=768,
                          n_heads=8, cross_attention_blocks=1, decoder_layers=7, decoder_heads=8),
        }
        if name not in presets:
            raise ValueError(f"unknown preset {name!r}; choose one of {sorted(presets)}")
        return cls(**{**presets[name], **overrides})

    def window_spec(self, **overrides):
        """The windowing.WindowSpec whose windows this model takes (same T_img, rate, H)."""
        from ..windowing import WindowSpec

        return WindowSpec(**{"n_obs_frames": self.n_obs_frames, "image_rate_hz": self.image_rate_hz,
                             "ft_rate_hz": self.ft_rate_hz, "horizon": self.horizon, "ft_window_s": self.ft_window_s,
                             "antialias": self.ft_antialias, "action_frame": self.action_frame, **overrides})

    @property
    def n_ft(self) -> int:
        """T_ft = round(r W) + 1 with W the F/T window's span (windowing's rule)."""
        return self.window_spec().n_ft

    @property
    def n_ft_tokens(self) -> int:
        """F/T tokens: ceil(T_ft / ft_patch) (T_ft with the paper's token per sample)."""
        return -(-self.n_ft // self.ft_patch)

    @property
    def n_ft_frame_tokens(self) -> int:
        """The last F/T tokens, those that hold the samples spanning the observed frames."""
        return -(-self.window_spec().n_ft_frames // self.ft_patch)

    @property
    def n_image_tokens(self) -> int:
        """L, tokens per image."""
        side = self.lite_grid if self.image_encoder == "lite" else self.image_px // self.patch_px
        return side * side

    @property
    def n_obs_tokens(self) -> int:
        """(cameras L T_img + T_ft) x d observation tokens (2 L T_img + T_ft in the paper; the F/T
        tokens :attr:`n_ft_tokens` in general), plus T_img pose tokens with ``use_proprio``."""
        return (self.n_cameras * self.n_image_tokens * self.n_obs_frames + (self.n_ft_tokens if self.use_ft else 0)
                + (self.n_obs_frames if self.use_proprio else 0))

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2)

    @classmethod
    def from_json(cls, text: str) -> "FMTConfig":
        values = json.loads(text)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"unknown FMTConfig fields {sorted(unknown)}")
        return cls(**values)
