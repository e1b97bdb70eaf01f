"""Notebook 07, exercise 1: how many F/T samples a window holds."""


def n_ft(rate_hz: float, window_s: float) -> int:
    """T_ft for an F/T window of ``window_s`` at ``rate_hz``: one sample every 1/r over W, both
    ends included, so round(r W) + 1."""
    return int(round(rate_hz * window_s)) + 1
