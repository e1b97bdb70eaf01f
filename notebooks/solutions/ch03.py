"""Notebook 03, exercise 1: the sensor's noise floor."""


def noise_psd(sigma: float, rate_hz: float) -> float:
    """The one-sided power spectral density of white noise of standard deviation ``sigma``
    sampled at ``rate_hz``: its power sigma^2 spread evenly over 0 to rate/2, so sigma^2 / (rate/2)
    = 2 sigma^2 dt (unit^2 / Hz)."""
    return 2.0 * sigma**2 / rate_hz
