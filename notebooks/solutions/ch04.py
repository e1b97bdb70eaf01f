"""Notebook 04, exercises 1 and 2: the window rule, and what an anti-aliased window shows of a short spike."""

import numpy as np


def boxcar_height(spike_n: float, width_s: float, rate_hz: float) -> float:
    """The height of a rectangular spike (``spike_n`` for ``width_s``) in an F/T window
    anti-aliased to ``rate_hz``: each slot is the mean of the native samples over its 1/r, so a
    spike inside one slot keeps its impulse, spread over the slot: spike x width x rate (the
    whole height once the spike lasts a slot or more)."""
    return spike_n * min(width_s * rate_hz, 1.0)


def window_by_time(ft_time_s: np.ndarray, ft: np.ndarray, anchor_s: float, n_ft: int, rate_hz: float) -> np.ndarray:
    """The (n_ft, 6) plainly decimated F/T window ending at ``anchor_s``: slot k stands for
    tau_k = anchor - (n_ft - 1 - k) / rate and takes the latest native sample at or before it
    (the stream's first sample where there is none yet)."""
    tau = anchor_s - (n_ft - 1 - np.arange(n_ft)) / rate_hz
    latest = np.searchsorted(ft_time_s, tau, side="right") - 1
    return ft[np.maximum(latest, 0)]
