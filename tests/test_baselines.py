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
        assert values.min() >= low and values.max() <= high
        assert values.max() - values.min() > 0.5 * (high - low)  # spread, not clustered
    assert len(sample_blind_scripts(GearBlindScript, 5, seed=0)) == 5


def test_a_blind_script_is_its_phases_in_order():
    script = GearBlindScript(slide_mm=12.0, slide_s=1.0, turn_deg=30.0, turn_rate_deg_s=15.0, press_mm=2.0, hold_s=0.5)
    a = script.actions(30.0)
    assert len(a) == 30 + 60 + 9 + 15 + 15
    assert np.isclose(a[:30, 2].sum(), 0.012) and np.isclose(a[99:, 2].sum(), 0.0)
    yaw = np.arctan2(a[30:90, 4], a[30:90, 3])  # rotation_6d's first column: (cos, sin, 0) of each step
    assert np.isclose(-yaw.sum(), np.deg2rad(30.0))  # counterclockwise from above = about the tool's -z
    assert np.all(a[:-15, 9] == 0.04) and np.all(a[-15:, 9] == 0.08)
    policy = blind_policy(script)
    assert policy.observes is False and np.isclose(policy.duration_s, len(a) / 30)


def test_the_search_keeps_its_best_point_and_says_what_every_point_did(tmp_path):
    seeds = DEVELOPMENT_SEEDS.seeds(2, offset=2000)
    best, table = search_blind_scripts("gear_assembly", seeds, TOOL, n_points=4, first_seeds=1, keep=2, max_duration_s=6.0)
    assert len(table) == 4 and set(GearBlindScript.SPACE) <= set(table.columns)
    kept = table.dropna(subset=["successes"])
    assert len(kept) == 2 and (kept["trials"] == 2).all()
    assert kept["stage1_successes"].min() >= table.drop(kept.index)["stage1_successes"].max()
    row = kept.sort_values(["successes", "lenient"], ascending=False).iloc[0]
    assert best == GearBlindScript(**{k: row[k] for k in GearBlindScript.SPACE})
    path = tmp_path / "blind.json"
    path.write_text(json.dumps({k: getattr(best, k) for k in GearBlindScript.SPACE}))
    assert load_blind_script("gear_assembly", path) == best
    path.write_text(json.dumps({"depth_mm": 3.0}))
    with pytest.raises(ValueError, match="not parameters of GearBlindScript"):
        load_blind_script("gear_assembly", path)
