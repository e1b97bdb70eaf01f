"""Force signatures in the frequency domain: is a task's F/T slow, or does its decisive event
carry power a 30 Hz sensor would lose? Both measured against the sensor's white-noise floor."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["noise_floor_psd", "ForceSpectrum", "force_spectrum"]


def noise_floor_psd(noise_std: float, rate_hz: float) -> float:
    """One-sided PSD of white noise of standard deviation ``noise_std`` sampled at ``rate_hz``:
    its power spread evenly over 0 to rate/2, 2 sigma^2 / rate (unit^2 / Hz)."""
    return 2.0 * noise_std**2 / rate_hz


@dataclass
class ForceSpectrum:
    """A signal's Welch PSD (``freqs_hz``, ``psd``), its noise floor, the share of its power
    below ``slow_hz``, and the power above ``slow_hz`` within ``half_window_s`` of the event
    (linear trend removed) over what the noise alone puts there (about 1: nothing fast)."""

    freqs_hz: np.ndarray
    psd: np.ndarray
    floor_psd: float
    power_below_slow: float
    event_power_above_slow_over_noise: float


def force_spectrum(time_s: np.ndarray, signal: np.ndarray, event_s: float, noise_std: float, *,
                   slow_hz: float = 5.0, half_window_s: float = 0.25, nperseg: int = 256) -> ForceSpectrum:
    """The :class:`ForceSpectrum` of a (N,) signal sampled at ``time_s`` (s), its event at
    ``event_s``, recorded with white noise of ``noise_std`` per sample."""
    from scipy.signal import periodogram, welch

    time_s, signal = np.asarray(time_s, dtype=float), np.asarray(signal, dtype=float)
    if time_s.shape != signal.shape or time_s.ndim != 1 or len(time_s) < 8:
        raise ValueError(f"need equally long 1-D time and signal of at least 8 samples, got {time_s.shape}, {signal.shape}")
    rate_hz = 1.0 / float(np.median(np.diff(time_s)))
    floor = noise_floor_psd(noise_std, rate_hz)
    f, psd = welch(signal - signal.mean(), fs=rate_hz, nperseg=min(nperseg, len(signal)))
    near = np.abs(time_s - event_s) < half_window_s
    if near.sum() < 8:
        raise ValueError(f"fewer than 8 samples within {half_window_s} s of the event at {event_s} s")
    f_event, p_event = periodogram(signal[near], fs=rate_hz, window="hann", detrend="linear")
    fast = f_event > slow_hz
    excess = p_event[fast].sum() * (f_event[1] - f_event[0]) / (floor * (rate_hz / 2 - slow_hz))
    return ForceSpectrum(f, psd, floor, float(psd[f < slow_hz].sum() / psd.sum()), float(excess))
