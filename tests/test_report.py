import pandas as pd
import pytest

from manipforce_lite.evaluate import wilson_interval
from manipforce_lite.report import format_p, markdown_tables


def _row(task, method, k, n, p=None, events=None, **extra):
    low, high = wilson_interval(k, n)
    return {"task": task, "method": method, "successes": k, "trials": n, "success_rate": k / n, "ci95_low": low,
            "ci95_high": high, "mcnemar_p_vs_fmt": p, "events_observed": events, **extra}


@pytest.mark.parametrize("p, text", [(None, ""), (float("nan"), ""), (1.0, "1"), (0.0625, "0.062"),
                                     (0.5078125, "0.51"), (0.0018, "0.0018"), (1.49e-9, "1.5e-09")])
def test_format_p(p, text):
    assert format_p(p) == text


def test_markdown_tables_pool_the_seeds_and_put_the_paper_beside():
    table_i = pd.DataFrame([
        _row("open_lid", "expert", 20, 20), _row("open_lid", "blind", 3, 20, p=0.001),
        _row("open_lid", "rgb_only_seed0", 0, 20, p=2e-5), _row("open_lid", "rgb_only_seed1", 1, 20, p=0.002),
        _row("open_lid", "fmt_seed0", 19, 20, events=1.0), _row("open_lid", "fmt_seed1", 12, 20, events=0.9),
        _row("open_lid", "rgb_proprio_seed0", 2, 20, p=0.0004),
        _row("open_lid", "rgb_only_all_seeds", 1, 40, p=3e-9), _row("open_lid", "fmt_all_seeds", 31, 40, events=0.95)])
    fig_8 = pd.DataFrame([_row("gear_assembly", "fmt_seed0", 14, 20, ft_rate_hz=200.0),
                          _row("gear_assembly", "ft_30hz_seed0", 19, 20, p=0.0625, ft_rate_hz=30.0)])
    text = markdown_tables({"table_i": table_i, "fig_7": pd.DataFrame(), "fig_8": fig_8})
    row = next(line for line in text.splitlines() if line.startswith("| open_lid |")).split(" | ")
    low, high = wilson_interval(31, 40)
    assert row[1] == f"20/20 ({100 * wilson_interval(20, 20)[0]:.0f}-100 %)"
    assert row[3].startswith("1/40 (0, 1; ") and row[5] == f"31/40 (19, 12; {100 * low:.0f}-{100 * high:.0f} %)"
    assert row[6] == "3.0e-09 / 4.0e-04 / 0.001" and row[7] == "95 %" and row[8] == "1.00 / 0.20 |"
    assert "Fig. 7" not in text  # no ablations: no table
    assert "| 30 Hz | 200 Hz | paper |" in text  # the rates rising
    assert "| gear_assembly | 19/20 (p 0.062) | 14/20 | 0.40 at 30 Hz ... 0.95 at 200 Hz |" in text
