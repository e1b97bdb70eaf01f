"""Training on a frozen image backbone without running it: its features of every frame of a
store, computed once.

The official code freezes DINOv2 (the paper does not say), so what its image tokens are made of
never changes while the F/T encoder, the fusion and the head learn. The same holds for any
frozen backbone (the kit's: the lite CNN of the task's RGB-only policy, ``copy_image_encoder``):
computing its features of every recorded frame once, and training every variant of the task on
them, saves the backbone's forward and backward passes at every step, most of a step's cost on a
CPU.

Augmentation survives in part: besides the frames as recorded, ``n_shifted_copies`` copies of
each episode's frames, each translated as a whole by one random shift (per camera, as
:class:`~manipforce_lite.windowing.WindowDataset` draws them per window), go through the
backbone too, and each training window takes one of the copies at random (validation: the
frames as recorded). Features are kept as float16: at 64 px, the lite encoder's 16 x 128 per
image are 4 KB.
"""

from __future__ import annotations

import numpy as np
import torch

from ..windowing import WindowDataset, image_indices, shift_frames
from .policy import CAMERAS

__all__ = ["FeatureWindowDataset"]


class FeatureWindowDataset:
    """The windows of ``windows`` with the images replaced by ``image_features``
    (cameras, T_img, L, F) float32, the frozen ``encoder``'s :meth:`features` of them.

    Args:
        windows: the windows (their images, resized and square, are what the encoder sees).
        encoder: a frozen image encoder (``FMTPolicy.image_encoder`` with ``freeze_backbone``).
        n_shifted_copies: translated copies of each episode's frames (0: none; ignored for
            validation windows, ``windows.train`` False).
        seed: draws the copies' shifts.
        batch_size: images per forward pass while building the cache.

    ``len`` and the windows' order are those of ``windows``; an item has the same keys, with
    ``image_features`` instead of ``cam_wide``/``cam_close``; :meth:`batch` assembles a whole
    batch at once (training uses it).
    """

    def __init__(self, windows: WindowDataset, encoder: torch.nn.Module, *, n_shifted_copies: int = 3, seed: int = 0,
                 batch_size: int = 256):
        if any(p.requires_grad for p in encoder.parameters()):
            raise ValueError("the encoder must be frozen (freeze_backbone=True): a training backbone's features change")
        if n_shifted_copies < 0:
            raise ValueError(f"n_shifted_copies must be >= 0, got {n_shifted_copies}")
        self.windows = windows
        self.cameras = tuple(c for c in CAMERAS if windows.images and c in windows.images[0])  # the policy's order
        copies = n_shifted_copies if windows.train and windows.shift_px else 0
        rng = np.random.default_rng(seed)
        device = next(encoder.parameters()).device
        was_training = encoder.training
        encoder.eval()
        # Per camera, every episode's frames one after another: (1 + copies, all frames, L, F) float16.
        self.first_frame = np.cumsum([0] + [len(e.image_time_s) for e in windows.episodes])[:-1]
        self.features: dict[str, torch.Tensor] = {}
        with torch.no_grad():
            for camera in self.cameras:
                per_episode = []
                for images in windows.images:
                    frames = images[camera]
                    versions = [frames] + [shift_frames(frames, *rng.integers(0, 2 * windows.shift_px + 1, 2),
                                                        windows.shift_px) for _ in range(copies)]
                    per_episode.append(torch.stack([_encode(encoder, v, batch_size, device) for v in versions]))
                self.features[camera] = torch.cat(per_episode, dim=1)
        encoder.train(was_training)
        # Everything else of every window, once: a batch is then a few index operations.
        items = [windows.item(i, images=False) for i in range(len(windows))]
        self.numeric = {key: torch.stack([item[key] for item in items]) for key in (items[0] if items else {})}
        episode, anchor = windows.index[:, 0], windows.index[:, 1]
        self.frame_rows = torch.from_numpy(self.first_frame[episode][:, None] + image_indices(anchor, windows.spec)[0])

    def __len__(self) -> int:
        return len(self.windows)

    @property
    def n_copies(self) -> int:
        """Versions of each frame in the cache: as recorded, plus the shifted copies."""
        return self.features[self.cameras[0]].shape[0] if self.cameras else 0

    def nbytes(self) -> int:
        return sum(t.numel() * t.element_size() for t in self.features.values())

    def batch(self, indices) -> dict:
        """The windows ``indices`` as one batch (what ``torch.utils.data.default_collate`` of
        their items gives), each camera of each training window from a random copy."""
        indices = torch.as_tensor(indices, dtype=torch.long).reshape(-1)
        out = {key: value[indices] for key, value in self.numeric.items()}
        rows = self.frame_rows[indices]  # B, T_img
        per_camera = []
        for camera in self.cameras:
            copy = torch.randint(0, self.n_copies, (len(indices), 1)) if self.windows.train \
                else torch.zeros((len(indices), 1), dtype=torch.long)
            per_camera.append(self.features[camera][copy, rows])  # B, T_img, L, F
        out["image_features"] = torch.stack(per_camera, dim=1).float()  # B, cameras, T_img, L, F
        return out

    def __getitem__(self, i: int) -> dict:
        return {key: value[0] for key, value in self.batch([i]).items()}


def _encode(encoder: torch.nn.Module, frames: np.ndarray, batch_size: int, device) -> torch.Tensor:
    """(N, S, S, 3) uint8 -> (N, L, F) float16 features."""
    out = []
    for start in range(0, len(frames), batch_size):
        x = torch.from_numpy(np.ascontiguousarray(frames[start:start + batch_size].transpose(0, 3, 1, 2)))
        out.append(encoder.features(x.to(device).float() / 255.0).to("cpu", torch.float16))
    return torch.cat(out)
