"""Notebook 08, exercise 1: the exact McNemar p-value from the discordant pairs."""

from math import comb


def mcnemar_p(n10: int, n01: int) -> float:
    """Two-sided exact McNemar p-value: under the null hypothesis each of the n = n10 + n01
    discordant pairs goes either way with probability 1/2, so the count n10 is Binomial(n, 1/2);
    the p-value is twice the smaller tail, P(X <= min(n10, n01)), at most 1 (1 without pairs)."""
    n = n10 + n01
    if n == 0:
        return 1.0
    tail = sum(comb(n, i) for i in range(min(n10, n01) + 1)) / 2**n
    return min(1.0, 2.0 * tail)
