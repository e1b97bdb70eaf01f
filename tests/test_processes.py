import numpy as np
import pandas as pd
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from manipforce_lite.evaluate import evaluate_policy
from manipforce_lite.gravity import ToolParams
from manipforce_lite.model import FMTConfig, FMTPolicy
from manipforce_lite.processes import map_in_processes, seed_chunks, spread_trials
from manipforce_lite.sim.rollout import RolloutSpec
from manipforce_lite.windowing import EpisodeArrays, Normalizer

TOOL = ToolParams(0.7, np.array([0.01, 0.01, 0.03]), np.array([0.8, -0.6, 1.1]), np.array([0.16, -0.12, 0.04]))


@given(n_seeds=st.integers(1, 30), parts=st.integers(1, 8), n_donors=st.integers(1, 7))
def test_chunks_keep_the_blocks_seeds_and_each_trials_donor(n_seeds, parts, n_donors):
    seeds = list(range(1000, 1000 + n_seeds))
    donors = [f"donor {k}" for k in range(n_donors)]
    chunks = seed_chunks(seeds, parts, donors)
    assert len(chunks) == min(parts, n_seeds)
    assert sum((c["seeds"] for c in chunks), []) == seeds
    assert all(c["seeds"] for c in chunks)
    # evaluate_policy shows trial k of a call donor k modulo their number: chunked, every trial
    # still gets the donor it gets in one call over the whole block.
    shown = [c["ft_donors"][k % n_donors] for c in chunks for k in range(len(c["seeds"]))]
    assert shown == [donors[k % n_donors] for k in range(n_seeds)]


def test_chunks_without_donors_and_bad_counts():
    assert seed_chunks([5, 6, 7], 2) == [{"seeds": [5, 6]}, {"seeds": [7]}]
    with pytest.raises(ValueError, match="parts must be at least 1"):
        seed_chunks([5], 0)
    with pytest.raises(ValueError, match="workers must be at least 1"):
        map_in_processes(evaluate_policy, [], 0)


def _small_fmt() -> FMTPolicy:
    torch.manual_seed(0)
    norm = Normalizer(np.r_[np.zeros(9), 0.04], np.r_[np.full(9, 0.001), 0.01], np.zeros(6), np.ones(6))
    return FMTPolicy(FMTConfig(image_px=32, lite_grid=2, d_model=32, n_heads=2, decoder_layers=1,
                               decoder_heads=2, num_inference_steps=4), norm).eval()


def test_trials_spread_over_processes_are_the_blocks_trials(monkeypatch):
    """A policy's trials with another trial's F/T, in two processes of one thread each, against
    one call here on one thread: the same rows, seed for seed."""
    policy, seeds = _small_fmt(), [50_020, 50_021, 50_022]
    spec = RolloutSpec(max_duration_s=0.4, ft_source="other_trial")
    donor_t = np.arange(0.0, 1.0, 0.005)
    donors = [EpisodeArrays(np.array([0.0, 1.0]), {}, donor_t, np.full((len(donor_t), 6), 2.0 * k),
                            np.zeros((1, 10)), f"donor {k}") for k in range(3)]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        alone = evaluate_policy(policy, "gear_assembly", seeds, TOOL, spec, ft_donors=donors)
    finally:
        torch.set_num_threads(threads)
    calls = [{"policy": policy, "task": "gear_assembly", "tool": TOOL, "spec": spec, **chunk}
             for chunk in seed_chunks(seeds, 2, donors)]
    spread = pd.concat(map_in_processes(evaluate_policy, calls, workers=2), ignore_index=True)
    pd.testing.assert_frame_equal(spread, alone)
    assert list(spread["seed"]) == seeds
    # The same, the chunking done for each of several calls in one pool.
    zeroed = RolloutSpec(max_duration_s=0.4, ft_source="zeroed")
    both = spread_trials(evaluate_policy, [{"policy": policy, "task": "gear_assembly", "seeds": seeds, "tool": TOOL,
                                            "spec": s, "ft_donors": donors} for s in (spec, zeroed)], workers=2)
    pd.testing.assert_frame_equal(both[0], alone)
    assert list(both[1]["seed"]) == seeds and not both[1].equals(both[0])
