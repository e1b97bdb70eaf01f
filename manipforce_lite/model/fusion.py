"""Frequency-aware multimodal embeddings and bi-directional cross-attention (paper, Sec. III-B).

Image tokens T_cam (T_img x L x d per camera) and F/T tokens T_ft (T_ft x d) get three learned
embeddings: spatial E_spatial (L x d, one per camera), frequency-aware E_freq (T_ft x d; the
images use it linearly resampled to T_img, endpoints aligned to the frame times; with an F/T
window longer than the frames' span, the rows that span the frames) and modality (cam1, cam2,
ft). Then

    T''_img = CA_img<-ft(Q = T'_img, K = V = T'_ft),   T''_ft = CA_ft<-img(Q = T'_ft, K = V = T'_img),
    T_obs = LN(FC(Cat(T''_img, T''_ft)))  in R^((2 L T_img + T_ft) x d).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import FMTConfig

__all__ = ["resample_frequency_embedding", "MultimodalEmbedding", "CrossAttentionBlock", "Fusion"]


def resample_frequency_embedding(e_freq: torch.Tensor, n_frames: int, align_corners: bool = True) -> torch.Tensor:
    """(T_ft, d) -> (n_frames, d) by linear interpolation along time. With ``align_corners`` the
    first and last rows land on the first and last frame (both span the same window); False
    reproduces the official code's sampling, which puts them half a step inside."""
    return F.interpolate(e_freq.T[None], size=n_frames, mode="linear", align_corners=align_corners)[0].T


class MultimodalEmbedding(nn.Module):
    def __init__(self, config: FMTConfig):
        super().__init__()
        d, L = config.d_model, config.n_image_tokens
        self.config = config
        self.spatial = nn.Parameter(torch.randn(config.n_cameras, L, d) * 0.02)
        self.frequency = nn.Parameter(torch.randn(config.n_ft_tokens, d) * 0.02)
        self.modality = nn.Parameter(torch.randn(config.n_cameras + 1, d) * 0.02)
        # The tracked pose (rgb_proprio): a modality embedding of its own, per observed frame.
        self.pose = nn.Parameter(torch.randn(config.n_obs_frames, d) * 0.02) if config.use_proprio else None

    def image_embedding(self) -> torch.Tensor:
        """(cameras, T_img, L, d): spatial + resampled frequency + modality."""
        c = self.config
        # The frames sit at the end of the F/T window: they share the last samples' times.
        frames = self.frequency[-c.n_ft_frame_tokens:]
        freq = resample_frequency_embedding(frames, c.n_obs_frames, c.freq_align_corners)
        return self.spatial[:, None] + freq[None, :, None] + self.modality[:c.n_cameras, None, None]

    def ft_embedding(self) -> torch.Tensor:
        """(T_ft, d): frequency + modality."""
        return self.frequency + self.modality[-1]


class CrossAttentionBlock(nn.Module):
    """Queries from one modality attend to the other's tokens, then a feed-forward; pre-norm, residual."""

    def __init__(self, d: int, heads: int, dropout: float):
        super().__init__()
        self.norm_q, self.norm_kv, self.norm_ff = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.attention = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.ff = nn.Sequential(nn.Linear(d, 4 * d), nn.GELU(), nn.Dropout(dropout), nn.Linear(4 * d, d))

    def forward(self, queries: torch.Tensor, context: torch.Tensor, need_weights: bool = False):
        kv = self.norm_kv(context)
        attended, weights = self.attention(self.norm_q(queries), kv, kv, need_weights=need_weights)
        x = queries + attended
        return x + self.ff(self.norm_ff(x)), weights


class Fusion(nn.Module):
    """Image and F/T tokens -> observation tokens (B, N_obs, d), with the config's switches."""

    def __init__(self, config: FMTConfig):
        super().__init__()
        self.config = config
        d = config.d_model
        self.embedding = MultimodalEmbedding(config) if config.use_embeddings else None
        n = config.cross_attention_blocks if (config.use_cross_attention and config.use_ft) else 0
        self.img_from_ft = nn.ModuleList([CrossAttentionBlock(d, config.n_heads, config.dropout) for _ in range(n)])
        self.ft_from_img = nn.ModuleList([CrossAttentionBlock(d, config.n_heads, config.dropout) for _ in range(n)])
        self.fc = nn.Linear(d, d)
        self.norm = nn.LayerNorm(d)

    def forward(self, image_tokens: torch.Tensor, ft_tokens: torch.Tensor | None, *,
                pose_tokens: torch.Tensor | None = None, return_attention: bool = False):
        """image_tokens (B, cameras, T_img, L, d); ft_tokens (B, T_ft, d) or None (RGB-only);
        pose_tokens (B, T_img, d) or None: extra tokens, appended after the cross-attention.

        Returns (B, cameras T_img L + T_ft [+ T_img], d), and with ``return_attention`` the last
        block's attention weights (img <- ft, ft <- img), averaged over heads.
        """
        B = image_tokens.shape[0]
        if self.embedding is not None:
            image_tokens = image_tokens + self.embedding.image_embedding()
            if ft_tokens is not None:
                ft_tokens = ft_tokens + self.embedding.ft_embedding()
        img = image_tokens.reshape(B, -1, image_tokens.shape[-1])
        weights = (None, None)
        for to_img, to_ft in zip(self.img_from_ft, self.ft_from_img):
            new_img, w_img = to_img(img, ft_tokens, need_weights=return_attention)
            new_ft, w_ft = to_ft(ft_tokens, img, need_weights=return_attention)
            img, ft_tokens, weights = new_img, new_ft, (w_img, w_ft)
        tokens = img if ft_tokens is None else torch.cat([img, ft_tokens], dim=1)
        if pose_tokens is not None:
            if self.embedding is not None and self.embedding.pose is not None:
                pose_tokens = pose_tokens + self.embedding.pose
            tokens = torch.cat([tokens, pose_tokens], dim=1)
        tokens = self.norm(self.fc(tokens))
        return (tokens, weights) if return_attention else tokens
