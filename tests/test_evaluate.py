import numpy as np
import pandas as pd
import pytest
from scipy.stats import binomtest

from manipforce_lite.evaluate import (detectable_effect, evaluate_expert, mcnemar_exact, mcnemar_power, paired_contrast,
                                      stratified_mcnemar, summarize, wilson_interval)


def test_wilson_interval():
    low, high = wilson_interval(19, 20)
    assert 0.76 < low < 0.77
    assert 0.99 < high <= 1.0
    assert wilson_interval(0, 20)[0] == 0.0
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_mcnemar_counts_only_discordant_pairs():
    a = np.array([1, 1, 1, 1, 1, 1, 1, 0, 0, 0], bool)
    b = np.array([1, 1, 0, 0, 0, 0, 0, 0, 0, 1], bool)
    result = mcnemar_exact(a, b)
    assert (result["both"], result["a_only"], result["b_only"], result["neither"]) == (2, 5, 1, 2)
    assert result["p_value"] == pytest.approx(binomtest(5, 6, 0.5).pvalue)  # 0.21875
    assert result["p_value"] == pytest.approx(0.21875)
    # Concordant pairs change nothing; no discordant pair at all gives p = 1.
    more = mcnemar_exact(np.concatenate([a, np.ones(30, bool)]), np.concatenate([b, np.ones(30, bool)]))
    assert more["p_value"] == result["p_value"]
    assert mcnemar_exact(a, a)["p_value"] == 1.0
    # 20 of 20 discordant pairs one way: a difference two Wilson intervals of 20 trials could miss.
    assert mcnemar_exact(np.ones(20, bool), np.zeros(20, bool))["p_value"] < 1e-5
    with pytest.raises(ValueError):
        mcnemar_exact(a, b[:5])


def _trials(seeds, success, lenient=None, damage=None):
    n = len(seeds)
    return pd.DataFrame({"seed": seeds, "success": success, "lenient_success": lenient if lenient is not None else success,
                         "damage": damage if damage is not None else [""] * n, "mean_force_n": np.ones(n),
                         "peak_force_n": np.arange(n, dtype=float), "time_to_success_s": np.full(n, 2.0)})


def test_the_stratified_test_sums_the_discordant_pairs_of_every_training_seed():
    # Seed 0: a good pair of policies (18 both), seed 1 a poor one; the discordant pairs decide.
    a0, b0 = np.array([1] * 18 + [1, 1], bool), np.array([1] * 18 + [0, 0], bool)
    a1, b1 = np.array([0] * 15 + [1, 1, 1, 1, 0], bool), np.array([0] * 15 + [0, 0, 0, 0, 1], bool)
    result = stratified_mcnemar([(a0, b0), (a1, b1)])
    assert (result["a_only"], result["b_only"], result["pairs"]) == (6, 1, 40)
    assert result["p_value"] == pytest.approx(binomtest(6, 7, 0.5).pvalue)
    assert result["difference"] == pytest.approx(5 / 40)
    assert result["difference_range"] == (0.1, 0.15)
    # One stratum is the plain exact McNemar.
    assert stratified_mcnemar([(a0, b0)])["p_value"] == mcnemar_exact(a0, b0)["p_value"]
    with pytest.raises(ValueError, match="at least one stratum"):
        stratified_mcnemar([])


def test_mcnemar_power_is_the_simulated_rejection_rate():
    rng = np.random.default_rng(0)
    n, effect, discordant = 30, 0.3, 0.4
    wins = rng.binomial(1, (discordant + effect) / (2 * discordant), size=(4000, n))
    differ = rng.random((4000, n)) < discordant
    a_only, b_only = (differ & (wins == 1)).sum(1), (differ & (wins == 0)).sum(1)
    rejected = np.mean([binomtest(int(k), int(k + m), 0.5).pvalue <= 0.05 if k + m else False
                        for k, m in zip(a_only, b_only)])
    assert mcnemar_power(n, effect, discordant) == pytest.approx(rejected, abs=0.025)
    assert mcnemar_power(n, 0.0, discordant) <= 0.05  # the exact test keeps its level
    with pytest.raises(ValueError, match="discordant_rate"):
        mcnemar_power(n, 0.5, 0.4)


def test_twenty_pairs_detect_only_large_differences():
    """With 20 pairs the smallest significant split is 6-0, and 80 % power needs a gap of about
    0.4-0.45; 150 pairs detect 0.2 at the discordance of a contrast like FMT's against RGB-only."""
    assert mcnemar_exact(np.ones(6, bool), np.zeros(6, bool))["p_value"] < 0.05
    assert mcnemar_exact(np.ones(5, bool), np.zeros(5, bool))["p_value"] > 0.05
    assert 0.35 <= detectable_effect(20, 0.3) <= 0.5
    assert detectable_effect(150, 0.3) <= 0.2 < detectable_effect(50, 0.3)
    assert detectable_effect(150, 0.3) <= detectable_effect(150, 0.6)  # more discordance, more noise


def test_paired_contrast_aligns_by_seed_and_refuses_other_seeds():
    a = _trials([3, 1, 2], [True, False, True])
    b = _trials([1, 2, 3], [True, False, False])  # another order: seed 1 fails for a, succeeds for b
    result = paired_contrast(a, b)
    assert (result["a_only"], result["b_only"], result["both"]) == (2, 1, 0)
    assert result["rate_a"] == pytest.approx(2 / 3)
    assert result["rate_b"] == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match="same seeds"):
        paired_contrast(a, _trials([1, 2, 4], [True, True, True]))


def test_summary_reports_strict_lenient_and_damage():
    trials = _trials([1, 2, 3, 4], [True, False, False, False], lenient=[True, True, False, False],
                     damage=["", "", "key stripped", "key stripped"])
    s = summarize(trials)
    assert (s["successes"], s["lenient_successes"]) == (1, 2)
    assert s["success_rate"] == 0.25
    assert s["damage"] == {"key stripped": 2}
    assert s["peak_force_n"] == 3.0
    assert (s["ci95_low"], s["ci95_high"]) == pytest.approx(wilson_interval(1, 4))


def test_summary_counts_the_events_a_policy_observed(tmp_path):
    trials = _trials([1, 2, 3, 4], [True, False, False, False]).assign(event_observed=[True, False, True, None])
    assert summarize(trials)["events_observed"] == pytest.approx(2 / 3)
    trials.to_csv(tmp_path / "t.csv", index=False)  # the empty cell reads back as NaN
    assert summarize(pd.read_csv(tmp_path / "t.csv"))["events_observed"] == pytest.approx(2 / 3)
    assert summarize(_trials([1], [True]))["events_observed"] is None


def test_the_expert_baseline_has_the_trials_columns():
    trials = evaluate_expert("gear_assembly", [50_000, 50_001])
    assert list(trials.columns[:4]) == ["seed", "success", "lenient_success", "damage"]
    assert trials["success"].all()
    assert (trials["damage"] == "").all()
    assert (trials["released_s"] < trials["time_to_success_s"] + 1e-9).all()  # placed, then counted
    assert (trials["peak_twist_nm"] < trials["strip_torque_nm"]).all()
