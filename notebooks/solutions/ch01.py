"""Notebook 01, exercise 1: three rests that identify the tool."""

from itertools import combinations

import numpy as np


def pick_three(g_at_rest: np.ndarray) -> list[int]:
    """The three rests whose gravity directions spread the most: the second singular value of
    the centred unit directions, the quantity ``identify_tool`` checks. Directions on one line
    (or a near one) leave the centre of mass along it unobservable; spread over a plane, three
    poses fix it."""
    g = np.asarray(g_at_rest, dtype=float)
    units = g / np.linalg.norm(g, axis=1, keepdims=True)

    def spread(rows) -> float:
        chosen = units[list(rows)]
        return float(np.linalg.svd(chosen - chosen.mean(axis=0), compute_uv=False)[1])

    return list(max(combinations(range(len(g)), 3), key=spread))
