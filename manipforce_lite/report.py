"""The grid's three tables as a reader sees them: markdown, the paper's numbers beside the kit's.

:func:`markdown_tables` turns :meth:`manipforce_lite.grid.Grid.tables` into the README's tables:
Table I one row per task (every method's successes, FMT pooled over its training seeds where
there are several, the paired McNemar p-values, the paper's real-robot rates), Fig. 7 and
Fig. 8 one row per task, each variant with its p-value against FMT.
"""

from __future__ import annotations

import math

from .paper import FIG_8_GEAR_SUCCESS_BY_RATE_HZ, TABLE_I

__all__ = ["markdown_tables", "format_p"]


def _missing(value) -> bool:
    """None, or the NaN a DataFrame holds for it."""
    return value is None or (isinstance(value, float) and math.isnan(value))


def format_p(p: float | None) -> str:
    """A p-value for a table: two significant digits, scientific below 0.001; '' for none."""
    if _missing(p):
        return ""
    return f"{p:.1e}" if p < 1e-3 else f"{p:.2g}"


def _count(row) -> str:
    return f"{int(row['successes'])}/{int(row['trials'])}"


def _interval(row) -> str:
    return f"{100 * row['ci95_low']:.0f}-{100 * row['ci95_high']:.0f} %"


def _method_cell(rows: dict, variant: str) -> tuple[str, str]:
    """``variant``'s successes (pooled over its training seeds, each seed's count in brackets,
    where the table pools them) and its p-value against FMT; ('', '') if it has not run."""
    seeds = sorted((name for name in rows if name.startswith(f"{variant}_seed")), key=lambda n: int(n.rsplit("seed", 1)[1]))
    pooled = rows.get(f"{variant}_all_seeds")
    if pooled is not None:
        each = ", ".join(str(int(rows[name]["successes"])) for name in seeds)
        return f"{_count(pooled)} ({each}; {_interval(pooled)})", format_p(pooled["mcnemar_p_vs_fmt"])
    if variant in rows:
        row = rows[variant]
    elif seeds:
        row = rows[seeds[0]]
    else:
        return "", ""
    return f"{_count(row)} ({_interval(row)})", format_p(row["mcnemar_p_vs_fmt"])


def markdown_tables(tables: dict) -> str:
    """Table I, Fig. 7 and Fig. 8 (``Grid.tables()``: pandas DataFrames with ``task``,
    ``method``, ``successes``, ``trials``, ``ci95_low``, ``ci95_high``, ``mcnemar_p_vs_fmt``,
    ``events_observed``; Fig. 8's with ``ft_rate_hz``) as three markdown tables, each with a
    header line saying what its p-values compare. A table without rows is left out."""
    parts = []
    table_i = tables["table_i"]
    if len(table_i):
        pooled = bool(table_i["method"].str.endswith("_all_seeds").any())
        parts.append(
            "Table I: successes (Wilson 95 % interval); p: exact McNemar against FMT on the same report seeds"
            + (" (FMT and RGB-only pooled over their training seeds, each seed's count in brackets, "
               "paired by training seed and report seed; the others against FMT's first seed)" if pooled else "")
            + "; events: FMT's trials whose decisive event fell inside an F/T window the policy was shown.\n")
        parts.append("| task | expert | blind script | RGB-only | RGB + pose | FMT | p: RGB-only / RGB + pose / blind "
                     "| events (FMT) | paper FMT / RGB-only |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for task, group in table_i.groupby("task", sort=False):
            rows = {r["method"]: r for _, r in group.iterrows()}
            cells = {v: _method_cell(rows, v) for v in ("expert", "blind", "rgb_only", "rgb_proprio", "fmt")}
            fmt = rows.get("fmt_all_seeds", next((r for name, r in rows.items() if name.startswith("fmt_seed")), None))
            seen = None if fmt is None else fmt.get("events_observed")
            events = "" if _missing(seen) else f"{100 * seen:.0f} %"
            paper = TABLE_I.get(task, {})
            parts.append(f"| {task} | {cells['expert'][0]} | {cells['blind'][0]} | {cells['rgb_only'][0]} "
                         f"| {cells['rgb_proprio'][0]} | {cells['fmt'][0]} "
                         f"| {cells['rgb_only'][1]} / {cells['rgb_proprio'][1]} / {cells['blind'][1]} | {events} "
                         f"| {paper.get('fmt', float('nan')):.2f} / {paper.get('rgb_only', float('nan')):.2f} |")
    for name, title, key, by_rate in (("fig_7", "Fig. 7: ablations", "method", False),
                                      ("fig_8", "Fig. 8: F/T rate", "ft_rate_hz", True)):
        table = tables[name]
        if not len(table):
            continue
        columns = list(dict.fromkeys(table[key]))
        columns = sorted(columns) if by_rate else columns  # rates rising; FMT first among the ablations
        heads = [f"{c:g} Hz" if by_rate else str(c).rsplit("_seed", 1)[0] for c in columns]
        parts.append(f"\n{title}: successes of one training seed (p: exact McNemar against FMT, "
                     f"the {'200 Hz point' if by_rate else 'first column'}, on the same report seeds)\n")
        parts.append("| task | " + " | ".join(heads) + (" | paper |" if by_rate else " |"))
        parts.append("| --- |" + " --- |" * (len(heads) + by_rate))
        for task, group in table.groupby("task", sort=False):
            rows = group.set_index(key)
            cells = []
            for c in columns:
                if c not in rows.index:
                    cells.append("")
                    continue
                row, p = rows.loc[c], format_p(rows.loc[c]["mcnemar_p_vs_fmt"])
                cells.append(_count(row) + (f" (p {p})" if p else ""))
            paper = ""
            if by_rate and task == "gear_assembly":
                paper = " ... ".join(f"{v:.2f} at {hz:g} Hz" for hz, v in sorted(FIG_8_GEAR_SUCCESS_BY_RATE_HZ.items()))
            parts.append(f"| {task} | " + " | ".join(cells) + (f" | {paper} |" if by_rate else " |"))
    return "\n".join(parts) + ("\n" if parts else "")
