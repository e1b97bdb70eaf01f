import json

import numpy as np
import pytest

from manipforce_lite.baselines import blind_policy, load_blind_script, sample_blind_scripts, search_blind_scripts
from manipforce_lite.config import DEVELOPMENT_SEEDS
from manipforce_lite.gravity import ToolParams
from manipforce_lite.sim.tasks.gear_assembly import GearBlindScript

TOOL = ToolParams(0.7, np.array([0.01, 0.01, 0.03]))


def test_blind_scripts_cover_their_space_reproducibly():
    scripts = sample_blind_scripts(GearBlindScript, 16, seed=3)
    assert scripts == sample_blind_scripts(GearBlindScript, 16, seed=3) != sample_blind_scripts(GearBlindScript, 16, 4)
    for name, (low, high) in GearBlindScript.SPACE.items():
        values = np.array([getattr(s, name) for s in scripts])
        assert values.min() >= low
        assert values.max() <= high
        assert values.max() - values.min() > 0.5 * (high - low)  # spread, not clustered
    assert len(sample_blind_scripts(GearBlindScript, 5, seed=0)) == 5


def test_a_blind_script_is_its_phases_in_order():
    script = GearBlindScript(slide_mm=12.0, slide_s=1.0, turn_deg=30.0, turn_rate_deg_s=15.0, press_mm=2.0, hold_s=0.5)
    a = script.actions(30.0)
    assert len(a) == 30 + 60 + 9 + 15 + 15
    assert np.isclose(a[:30, 2].sum(), 0.012)
    assert np.isclose(a[99:, 2].sum(), 0.0)
    yaw = np.arctan2(a[30:90, 4], a[30:90, 3])  # rotation_6d's first column: (cos, sin, 0) of each step
    assert np.isclose(-yaw.sum(), np.deg2rad(30.0))  # counterclockwise from above = about the tool's -z
    assert np.all(a[:-15, 9] == 0.04)
    assert np.all(a[-15:, 9] == 0.08)
    policy = blind_policy(script)
    assert policy.observes is False
    assert np.isclose(policy.duration_s, len(a) / 30)


def test_the_search_keeps_its_best_point_and_says_what_every_point_did(tmp_path):
    seeds = DEVELOPMENT_SEEDS.seeds(2, offset=2000)
    best, table = search_blind_scripts("gear_assembly", seeds, TOOL, n_points=4, first_seeds=1, keep=2, max_duration_s=6.0)
    assert len(table) == 4
    assert set(GearBlindScript.SPACE) <= set(table.columns)
    kept = table.dropna(subset=["successes"])
    assert len(kept) == 2
    assert (kept["trials"] == 2).all()
    assert kept["stage1_successes"].min() >= table.drop(kept.index)["stage1_successes"].max()
    row = kept.sort_values(["successes", "lenient"], ascending=False).iloc[0]
    assert best == GearBlindScript(**{k: row[k] for k in GearBlindScript.SPACE})
    path = tmp_path / "blind.json"
    path.write_text(json.dumps({k: getattr(best, k) for k in GearBlindScript.SPACE}))
    assert load_blind_script("gear_assembly", path) == best
    path.write_text(json.dumps({"depth_mm": 3.0}))
    with pytest.raises(ValueError, match="not parameters of GearBlindScript"):
        load_blind_script("gear_assembly", path)


def test_a_search_measures_its_smaller_prefixes_and_how_the_best_grew(monkeypatch):
    """The best of each prefix's first stage runs the second stage too, so the growth of the best
    found with the number of points is read from one search."""
    import manipforce_lite.baselines as baselines
    from manipforce_lite.baselines import search_growth

    def fake_points(task, scripts, seeds, tool, max_duration_s, n_action_steps, workers, executor=None):
        # Scripts score by their slide: the first stage sees points 1 and 5 as best of all 8,
        # point 1 as best of the first 4; the second stage prefers point 5.
        score = {round(s.slide_mm, 9): k for k, s in enumerate(sampled)}
        firsts = {1: 3, 5: 4}
        seconds = {1: 10, 5: 20}
        k = [score[round(s.slide_mm, 9)] for s in scripts]
        if len(seeds) == 1:
            return [(firsts.get(i, 0), 0) for i in k]
        return [(seconds.get(i, 1), 0) for i in k]

    sampled = sample_blind_scripts(GearBlindScript, 8, 0)
    monkeypatch.setattr(baselines, "_evaluate_points", fake_points)
    seeds = DEVELOPMENT_SEEDS.seeds(32, offset=1000)
    best, table = search_blind_scripts("gear_assembly", seeds, TOOL, n_points=8, first_seeds=1,
                                       keep=1, prefixes=(4,))
    assert best == sampled[5]
    assert sorted(table.dropna(subset=["successes"]).index) == [1, 5]  # the best of the first 4, and of all 8
    growth = search_growth(table, keep=1, sizes=[4, 8])
    assert list(growth["n_points"]) == [4, 8]
    assert list(growth["successes"]) == [10, 20]
    assert list(growth["rate"]) == [10 / 32, 20 / 32]
    with pytest.raises(ValueError, match="search with prefixes including 1"):
        search_growth(table, keep=1, sizes=[1])  # point 0 alone: it never ran the second stage
    with pytest.raises(ValueError, match="must lie in 1..n_points"):
        search_blind_scripts("gear_assembly", seeds, TOOL, n_points=8, first_seeds=1, keep=1, prefixes=(16,))
