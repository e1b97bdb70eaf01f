import pandas as pd
import pytest

from manipforce_lite.evaluate import wilson_interval
from manipforce_lite.report import blind_growth, format_p, markdown_tables


def _row(task, method, k, n, p=None, events=None, seeds=1, per_seed=None, pairs=None, power=None, detects=None, **extra):
    low, high = wilson_interval(k, n)
    return {"task": task, "method": method, "training_seeds": seeds, "successes": k, "trials": n,
            "per_seed": per_seed or str(k), "success_rate": k / n, "ci95_low": low, "ci95_high": high,
            "mcnemar_p_vs_fmt": p, "pairs": pairs, "power_at_min_effect": power, "detectable_effect": detects,
            "events_observed": events, **extra}


@pytest.mark.parametrize("p, text", [(None, ""), (float("nan"), ""), (1.0, "1"), (0.0625, "0.062"),
                                     (0.5078125, "0.51"), (0.0018, "0.0018"), (1.49e-9, "1.5e-09")])
def test_format_p(p, text):
    assert format_p(p) == text


def test_markdown_tables_pool_the_seeds_and_put_the_paper_beside():
    table_i = pd.DataFrame([
        _row("open_lid", "expert", 20, 20, seeds=0), _row("open_lid", "blind", 3, 20, p=0.001, seeds=0, pairs=40,
                                                               power=0.9, detects=0.18),
        _row("open_lid", "rgb_only", 1, 40, p=3e-9, seeds=2, per_seed="0 1", pairs=40, power=0.95, detects=0.15),
        _row("open_lid", "fmt", 31, 40, events=0.95, seeds=2, per_seed="19 12"),
        _row("open_lid", "rgb_proprio", 2, 20, p=0.0004, pairs=20, power=0.4, detects=None)])
    fig_8 = pd.DataFrame([_row("gear_assembly", "fmt", 14, 20, ft_rate_hz=200.0),
                          _row("gear_assembly", "ft_30hz", 19, 20, p=0.0625, pairs=20, power=0.3, detects=0.45,
                               ft_rate_hz=30.0)])
    text = markdown_tables({"table_i": table_i, "fig_7": pd.DataFrame(), "fig_8": fig_8})
    row = next(line for line in text.splitlines() if line.startswith("| open_lid |")).split(" | ")
    low, high = wilson_interval(31, 40)
    assert row[1] == f"20/20 ({100 * wilson_interval(20, 20)[0]:.0f}-100 %)"
    assert row[3].startswith("1/40 (0, 1; ")
    assert row[5] == f"31/40 (19, 12; {100 * low:.0f}-{100 * high:.0f} %)"
    assert row[4].startswith("2/20 (")
    assert "(2;" not in row[4]  # one training seed: no per-seed counts
    assert row[6] == "3.0e-09 / 4.0e-04 / 0.001"
    assert row[7] == "0.15 / > 1 / 0.18"
    assert row[8] == "95 %"
    assert row[9] == "1.00 / 0.20 |"
    # Whether the pre-registered effect was detectable: 2 of the 3 contrasts had 80 % power.
    assert "A difference of 0.2 was detectable (80 % power at the observed discordance) in 2 of 3 contrasts" in text
    assert "Fig. 7" not in text  # no ablations: no table
    assert "| 30 Hz | 200 Hz | paper |" in text  # the rates rising
    assert "| gear_assembly | 19/20 (p 0.062; detects 0.45) | 14/20 | 0.40 at 30 Hz ... 0.95 at 200 Hz |" in text
    assert "in 0 of 1 contrasts" in text


def test_blind_growth_reads_the_best_found_of_each_prefix_from_the_blind_cells_search(tmp_path):
    from types import SimpleNamespace

    from manipforce_lite.grid import BlindSearchSizes

    grid = SimpleNamespace(results_dir=None, root=tmp_path, spec=SimpleNamespace(
        blind=BlindSearchSizes(n_points=4, first_seeds=1, keep=1, n_seeds=8, prefixes=(2,))))
    assert blind_growth(grid, "gear_assembly") is None
    (tmp_path / "gear_assembly").mkdir()
    pd.DataFrame({"stage1_successes": [1, 0, 0, 1], "stage1_lenient": [0, 0, 0, 1],
                  "successes": [3, None, None, 5], "lenient": [3, None, None, 6], "trials": [8, None, None, 8]}
                 ).to_csv(tmp_path / "gear_assembly" / "blind_search.csv", index=False)
    growth = blind_growth(grid, "gear_assembly")
    assert list(growth["n_points"]) == [2, 4] and list(growth["successes"]) == [3, 5]
