"""Notebook 07, exercises 1 and 2: how many F/T samples a window holds, and what the no-cross-attention switch removes."""


def n_ft(rate_hz: float, window_s: float) -> int:
    """T_ft for an F/T window of ``window_s`` at ``rate_hz``: one sample every 1/r over W, both
    ends included, so round(r W) + 1."""
    return int(round(rate_hz * window_s)) + 1


def cross_attention_parameters(d_model: int, n_blocks: int) -> int:
    """What the no-cross-attention variant lacks: ``n_blocks`` blocks in each of two directions,
    each three LayerNorms (2d each), a multi-head attention (four d x d projections with biases:
    4d^2 + 4d) and a feed-forward d -> 4d -> d (4d^2 + 4d and 4d^2 + d)."""
    d = d_model
    per_block = 3 * 2 * d + (4 * d * d + 4 * d) + (4 * d * d + 4 * d) + (4 * d * d + d)
    return 2 * n_blocks * per_block
