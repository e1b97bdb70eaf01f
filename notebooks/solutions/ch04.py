"""Notebook 04, exercise 1: what an anti-aliased window shows of a short spike."""


def boxcar_height(spike_n: float, width_s: float, rate_hz: float) -> float:
    """The height of a rectangular spike (``spike_n`` for ``width_s``) in an F/T window
    anti-aliased to ``rate_hz``: each slot is the mean of the native samples over its 1/r, so a
    spike inside one slot keeps its impulse, spread over the slot: spike x width x rate (the
    whole height once the spike lasts a slot or more)."""
    return spike_n * min(width_s * rate_hz, 1.0)
