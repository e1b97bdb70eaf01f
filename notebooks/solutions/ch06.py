"""Notebook 06, exercise 1: how long the EMA of the weights remembers."""

import math


def first_step_averaging(n_steps: float, power: float) -> int:
    """The first step s at which the EMA, with decay d_s = 1 - (1 + s)^-power, averages over at
    least ``n_steps`` steps: 1 / (1 - d_s) = (1 + s)^power >= n, so s >= n^(1/power) - 1."""
    return math.ceil(n_steps ** (1.0 / power) - 1.0)
