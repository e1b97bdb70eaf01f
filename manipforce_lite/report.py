"""The grid's three tables: computed from its trials, and as a reader sees them, in markdown with
the paper's numbers beside the kit's.

:func:`grid_tables` (what :meth:`manipforce_lite.grid.Grid.tables` returns) pools each method's
trials over its training seeds and pairs every contrast with FMT on the same report seeds, after
:func:`check_pooling` has checked that the pooled cells ran on the same code.
:func:`markdown_tables` turns those tables into the README's markdown:
Table I one row per task (every method's successes pooled over its training seeds where there
are several, each seed's count beside, the paired McNemar p-values stratified by training seed,
the difference each contrast could detect, the paper's real-robot rates), Fig. 7 and Fig. 8 one
row per task, each variant with its p-value against FMT.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from .cells import KINDS, method_name
from .evaluate import detectable_effect, mcnemar_power, paired_successes, stratified_mcnemar, summarize
from .files import write_bytes_atomic
from .paper import FIG_8_GEAR_SUCCESS_BY_RATE_HZ, TABLE_I
from .variants import RATE_VARIANTS_HZ

__all__ = ["grid_trials", "seed_trials", "grid_tables", "check_pooling", "markdown_tables", "write_grid_tables",
           "format_p", "reading_notes", "blind_growth"]


def grid_trials(grid, task: str, method: str) -> pd.DataFrame | None:
    """The trials table of one of ``grid``'s finished trials cells, from its summary or else its
    root; None if it has not run on the grid's report seeds (a table of another size is not the
    grid's)."""
    name = Path(task) / "trials" / f"{method}.csv"
    for folder in (grid.results_dir, grid.root):
        if folder is not None and (folder / name).exists():
            table = pd.read_csv(folder / name)
            return table if list(table["seed"]) == grid.spec.report_seeds() else None
    return None


def seed_trials(grid, task: str, variant: str, n_seeds: int | None = None) -> dict:
    """{training seed (None for the untrained): trials table} of ``variant`` that have run (of its
    first ``n_seeds`` training seeds, with that)."""
    if variant in ("expert", "blind"):
        trials = grid_trials(grid, task, variant)
        return {} if trials is None else {None: trials}
    found = {seed: grid_trials(grid, task, method_name(variant, seed))
             for seed in grid.spec.training_seeds(variant)[:n_seeds]}
    return {seed: t for seed, t in found.items() if t is not None}


def grid_tables(grid) -> dict:
    """Table I, Fig. 7 and Fig. 8 from the trials CSVs there are (pandas DataFrames, after
    ``Grid.verify`` and :func:`check_pooling`): one row per task and method (a variant pooled
    over the training seeds whose trials have run, or ``expert`` / ``blind``) with
    ``successes`` / ``trials``, each training seed's successes (``per_seed``, space-separated),
    the rate and its Wilson 95 % interval, and the contrast with the task's FMT:
    ``mcnemar_p_vs_fmt`` (exact McNemar on the same report seeds, stratified by training seed:
    :func:`~manipforce_lite.evaluate.stratified_mcnemar`; an untrained method is paired with
    every FMT seed's trials), ``pairs``, ``difference_vs_fmt`` (its rate minus FMT's, pooled)
    and its range across the seeds, ``power_at_min_effect`` (the exact test's power at the
    protocol's smallest effect, 0.2 by default, at the observed discordance) and
    ``detectable_effect`` (the difference it detects with the protocol's power);
    ``events_observed``: the fraction of the trials with a decisive event in which the event
    fell inside an F/T window the policy was shown (None for a method without one)."""
    grid.verify()
    check_pooling(grid)
    rows = {"table_i": [], "fig_7": [], "fig_8": []}
    for task in grid.spec.tasks:
        groups = {"table_i": ["expert", "blind", "rgb_only", "fmt", "rgb_proprio"]}
        if task in grid.spec.ablation_tasks:
            groups["fig_7"] = ["fmt", *grid.spec.ablations]
        if task in grid.spec.rate_tasks:
            groups["fig_8"] = ["fmt", *grid.spec.rates]
        for table, variants in groups.items():
            for variant in variants:
                # Fig. 7's and Fig. 8's FMT over the training seeds its variants have.
                n_seeds = None if table == "table_i" else grid.spec.n_variant_training_seeds
                row = _row(grid, task, variant, n_seeds)
                if row is not None:
                    if table == "fig_8":
                        row["ft_rate_hz"] = RATE_VARIANTS_HZ[variant]
                    rows[table].append(row)
    return {name: pd.DataFrame(r) for name, r in rows.items()}


def _row(grid, task: str, variant: str, n_seeds: int | None = None) -> dict | None:
    """One table row (see :func:`grid_tables`), None if none of ``variant``'s trials has run;
    ``n_seeds``: of the first training seeds only."""
    seeds = seed_trials(grid, task, variant, n_seeds)
    if not seeds:
        return None
    s = summarize(pd.concat(list(seeds.values()), ignore_index=True))
    row = {"task": task, "method": variant, "training_seeds": len([k for k in seeds if k is not None]),
           "successes": s["successes"], "trials": s["trials"],
           "per_seed": " ".join(str(int(t["success"].astype(bool).sum())) for t in seeds.values()),
           "success_rate": s["success_rate"], "ci95_low": s["ci95_low"], "ci95_high": s["ci95_high"],
           "lenient_rate": s["lenient_rate"], "mcnemar_p_vs_fmt": None, "pairs": None, "difference_vs_fmt": None,
           "difference_low": None, "difference_high": None, "power_at_min_effect": None, "detectable_effect": None,
           "damage": ", ".join(f"{k}: {n}" for k, n in s["damage"].items()), "events_observed": s["events_observed"]}
    fmt = seed_trials(grid, task, "fmt")
    if variant == "fmt" or not fmt:
        return row
    strata = [(fmt[k], seeds[None if None in seeds else k]) for k in fmt if None in seeds or k in seeds]
    if not strata:
        return row
    protocol = grid.protocol()
    min_effect, alpha, power = (0.2, 0.05, 0.8) if protocol is None else \
        (protocol.min_effect, protocol.alpha, protocol.power)
    test = stratified_mcnemar([paired_successes(a, b) for a, b in strata])
    discordant = (test["a_only"] + test["b_only"]) / test["pairs"]
    row.update(mcnemar_p_vs_fmt=test["p_value"], pairs=test["pairs"], difference_vs_fmt=-test["difference"],
               difference_low=-test["difference_range"][1], difference_high=-test["difference_range"][0],
               power_at_min_effect=mcnemar_power(test["pairs"], min_effect, max(discordant, min_effect), alpha),
               detectable_effect=detectable_effect(test["pairs"], discordant, alpha, power))
    return row


def check_pooling(grid) -> None:
    """ValueError naming the cells unless, per task, every finished trials cell (and the train
    cell of each policy) ran on the same code of each group it depends on
    (its kind's ``CellKind.code_groups``), or the protocol declares the change of
    that group (cells that recorded no code count as ``"unrecorded"``)."""
    protocol = grid.protocol()
    for task in grid.spec.tasks:
        seen: dict[str, dict[str, list[str]]] = {}
        for cell in grid.cells():
            if cell.task != task or not KINDS[cell.kind].reports or grid_trials(grid, task, cell.method) is None:
                continue
            # The training its policy came from, if any: the cells it needs whose code holds the model's.
            trained = [need for need in cell.needs if "model" in KINDS[need.split("/")[1]].code_groups]
            untrained = not trained
            for name in [cell.name, *trained]:
                marker = grid.marker(name)
                if marker is None:  # a trials table without its cell's record (a hand-made grid)
                    continue
                code = marker.get("provenance", {}).get("code")
                if code is None:
                    if protocol is None or not protocol.declares("unrecorded", task):
                        raise ValueError(f"{name}: its marker records no code hash, so its results cannot be "
                                         f"pooled with others unless the protocol declares 'unrecorded' cells")
                    continue
                for group, value in code.items():
                    if not (untrained and group == "model"):  # the expert and the blind script run no model
                        seen.setdefault(group, {}).setdefault(value, []).append(name)
        for group, values in seen.items():
            if len(values) > 1 and (protocol is None or not protocol.declares(group, task)):
                example = "; ".join(f"{v}: {', '.join(names[:3])}" for v, names in values.items())
                raise ValueError(f"{task}: cells ran on different {group!r} code ({example}); rerun them, or "
                                 f"declare the change in the protocol's declared_code_changes")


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


def _seeds(row) -> int:
    return 0 if _missing(row.get("training_seeds")) else int(row["training_seeds"])


def _count_cell(row) -> str:
    """Successes, each training seed's in brackets where there are several, and the interval."""
    each = f"{', '.join(str(row['per_seed']).split())}; " if _seeds(row) > 1 else ""
    return f"{_count(row)} ({each}{_interval(row)})"


def _detectable(row) -> str:
    """The difference the contrast detects with 80 % power ('> 1' if none)."""
    if _missing(row.get("pairs")):
        return ""
    effect = row.get("detectable_effect")
    return "> 1" if _missing(effect) else f"{effect:.2f}"


def _power_note(table, min_effect: float = 0.2) -> str:
    """Whether the pre-registered effect was detectable in every contrast of ``table``."""
    contrasts = table.dropna(subset=["pairs"]) if "pairs" in table else table.iloc[:0]
    if not len(contrasts):
        return ""
    power = contrasts["power_at_min_effect"].astype(float)
    enough = int((power >= 0.8).sum())
    return (f" A difference of {min_effect:g} was detectable (80 % power at the observed discordance) in {enough} of "
            f"{len(contrasts)} contrasts; 'detects' gives the difference each could detect.")


def markdown_tables(tables: dict, min_effect: float = 0.2) -> str:
    """Table I, Fig. 7 and Fig. 8 (``Grid.tables()``: pandas DataFrames with ``task``,
    ``method``, ``training_seeds``, ``successes``, ``trials``, ``per_seed``, ``ci95_low``,
    ``ci95_high``, ``mcnemar_p_vs_fmt``, ``pairs``, ``power_at_min_effect``,
    ``detectable_effect``, ``events_observed``; Fig. 8's with ``ft_rate_hz``) as three markdown
    tables, each with a header line saying what its counts and p-values are and whether the
    pre-registered ``min_effect`` could have been detected. A table without rows is left out."""
    parts = _table_i_markdown(tables["table_i"], min_effect) if len(tables["table_i"]) else []
    for name, title, key, by_rate in (("fig_7", "Fig. 7: ablations", "method", False),
                                      ("fig_8", "Fig. 8: F/T rate", "ft_rate_hz", True)):
        if len(tables[name]):
            parts += _figure_markdown(tables[name], title, key, by_rate, min_effect)
    return "\n".join(parts) + ("\n" if parts else "")


def _table_i_markdown(table_i, min_effect: float) -> list[str]:
    """Table I's markdown lines (:func:`markdown_tables`)."""
    parts = []
    seeds = int(table_i["training_seeds"].max())
    parts.append(
        "Table I: successes (Wilson 95 % interval)"
        + (f"; trained methods pooled over their training seeds (up to {seeds}, each seed's count in brackets)"
           if seeds > 1 else "")
        + "; p: exact McNemar against FMT on the same report seeds"
        + (", stratified by training seed" if seeds > 1 else "")
        + "; detects: the difference in success rates the contrast detects with 80 % power; events: FMT's "
          "trials whose decisive event fell inside an F/T window the policy was shown." + _power_note(table_i, min_effect)
        + "\n")
    parts.append("| task | expert | blind script | RGB-only | RGB + pose | FMT | p: RGB-only / RGB + pose / blind "
                 "| detects | events (FMT) | paper FMT / RGB-only |\n"
                 "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for task, group in table_i.groupby("task", sort=False):
        rows = {r["method"]: r for _, r in group.iterrows()}
        cell = {v: _count_cell(rows[v]) if v in rows else "" for v in ("expert", "blind", "rgb_only", "rgb_proprio", "fmt")}
        p = {v: format_p(rows[v]["mcnemar_p_vs_fmt"]) if v in rows else "" for v in ("rgb_only", "rgb_proprio", "blind")}
        detects = {v: _detectable(rows[v]) if v in rows else "" for v in ("rgb_only", "rgb_proprio", "blind")}
        seen = rows["fmt"].get("events_observed") if "fmt" in rows else None
        events = "" if _missing(seen) else f"{100 * seen:.0f} %"
        paper = TABLE_I.get(task, {})
        parts.append(f"| {task} | {cell['expert']} | {cell['blind']} | {cell['rgb_only']} | {cell['rgb_proprio']} "
                     f"| {cell['fmt']} | {p['rgb_only']} / {p['rgb_proprio']} / {p['blind']} "
                     f"| {detects['rgb_only']} / {detects['rgb_proprio']} / {detects['blind']} | {events} "
                     f"| {paper.get('fmt', float('nan')):.2f} / {paper.get('rgb_only', float('nan')):.2f} |")
    return parts


def _figure_markdown(table, title: str, key: str, by_rate: bool, min_effect: float) -> list[str]:
    """Fig. 7's or Fig. 8's markdown lines (:func:`markdown_tables`): a column per ``key`` value."""
    parts = []
    columns = list(dict.fromkeys(table[key]))
    columns = sorted(columns) if by_rate else columns  # rates rising; FMT first among the ablations
    heads = [f"{c:g} Hz" if by_rate else str(c) for c in columns]
    seeds = int(table["training_seeds"].max())
    pooled = f"pooled over {seeds} training seeds (each seed's in brackets)" if seeds > 1 else "of one training seed"
    parts.append(f"\n{title}: successes {pooled}; p: exact McNemar against FMT, the "
                 f"{'200 Hz point' if by_rate else 'first column'}, on the same report seeds"
                 f"{', stratified by training seed' if seeds > 1 else ''}." + _power_note(table, min_effect) + "\n")
    parts.append("| task | " + " | ".join(heads) + (" | paper |" if by_rate else " |"))
    parts.append("| --- |" + " --- |" * (len(heads) + by_rate))
    for task, group in table.groupby("task", sort=False):
        rows = group.set_index(key)
        cells = []
        for c in columns:
            if c not in rows.index:
                cells.append("")
                continue
            row = rows.loc[c]
            p, detects = format_p(row["mcnemar_p_vs_fmt"]), _detectable(row)
            each = f" ({', '.join(str(row['per_seed']).split())})" if _seeds(row) > 1 else ""
            cells.append(_count(row) + each + (f" (p {p}; detects {detects})" if p else ""))
        paper = ""
        if by_rate and task == "gear_assembly":
            paper = " ... ".join(f"{v:.2f} at {hz:g} Hz" for hz, v in sorted(FIG_8_GEAR_SUCCESS_BY_RATE_HZ.items()))
        parts.append(f"| {task} | " + " | ".join(cells) + (f" | {paper} |" if by_rate else " |"))
    return parts


_LABELS = {"expert": "expert", "blind": "blind script", "rgb_only": "RGB-only", "rgb_proprio": "RGB + pose", "fmt": "FMT"}


def _median(values) -> str:
    """The median of the values there are, two decimals; 'none' without any."""
    values = [float(v) for v in values if not _missing(v)]
    return f"{np.median(values):.2f}" if values else "none"


def reading_notes(grid) -> str:
    """The facts the "Reading the tables" paragraphs of docs/results.md rest on, per task of ``grid``
    (a :class:`~manipforce_lite.grid.Grid` whose trials have run), computed from its trials
    CSVs so that a pooled number cannot be one seed's: for each method of Table I its
    successes per training seed, what broke (pooled counts), the median time it let go and its
    median mean contact force (pooled over its seeds), and for FMT the share of trials whose
    decisive event fell inside an observed F/T window. Markdown, one list per task."""
    lines = []
    for task in grid.spec.tasks:
        lines.append(f"**{task}**\n")
        fmt_seeds = None
        for variant, label in _LABELS.items():
            seeds = seed_trials(grid, task, variant)
            if not seeds:
                continue
            trials = pd.concat(list(seeds.values()), ignore_index=True)
            n = len(next(iter(seeds.values())))
            each = [int(t["success"].astype(bool).sum()) for t in seeds.values()]
            counts = f"{sum(each)}/{len(trials)}" + (f" (seeds {', '.join(map(str, each))} of {n})" if len(each) > 1 else "")
            broke = ", ".join(f"{k} {v}" for k, v in sorted(summarize(trials)["damage"].items())) or "nothing"
            failed = trials[~trials["success"].astype(bool)]
            release, release_failed = _median(trials["released_s"]), _median(failed["released_s"])
            release = "no release recorded" if release == "none" else \
                f"median release {release} s" + (f" (failed trials: {release_failed} s)" if release_failed != "none" else "")
            lines.append(f"- {label}: {counts} succeeded; broke: {broke}; {release}; median mean contact force "
                         f"{_median(trials['mean_force_n'])} N")
            if variant == "blind" and grid.spec.blind.prefixes:
                lines[-1] += "; " + _growth_text(blind_growth(grid, task))
            if variant == "fmt":
                fmt_seeds = each
                if "event_observed" in trials:
                    seen = trials["event_observed"].dropna().astype(bool)
                    if len(seen):
                        lines[-1] += f"; decisive event inside an observed F/T window in {int(seen.sum())} of {len(seen)}"
        if fmt_seeds and len(fmt_seeds) > 1:
            lines.append(f"- FMT's spread across training seeds: {min(fmt_seeds)}-{max(fmt_seeds)} of "
                         f"{grid.spec.n_trials} (a fresh run on another CPU is judged against it)")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def blind_growth(grid, task: str) -> pd.DataFrame | None:
    """How the best blind script of ``task`` grew with the search's size, on its development seeds
    (:func:`~manipforce_lite.baselines.search_growth` over the grid's prefixes and the whole
    search), from the blind cell's ``blind_search.csv``; None before the search has run."""
    from .baselines import search_growth

    for folder in (grid.results_dir, grid.root):
        path = None if folder is None else folder / task / "blind_search.csv"
        if path is not None and path.exists():
            b = grid.spec.blind
            return search_growth(pd.read_csv(path), b.keep, sorted({*b.prefixes, b.n_points}))
    return None


def _growth_text(growth: pd.DataFrame | None) -> str:
    if growth is None:
        return "its search's growth not found"
    return "best found on the search's development seeds, by points searched: " + ", ".join(
        f"{r.n_points}: {r.successes}/{r.trials}" for r in growth.itertuples())


def write_grid_tables(grid, out_dir: str | Path | None = None, tables: dict | None = None) -> dict[str, Path]:
    """``grid``'s three tables (``tables``, default :func:`grid_tables`) as CSVs (``table_i.csv``,
    ``fig_7.csv``, ``fig_8.csv``) and as markdown with the paper's numbers beside them
    (``tables.md``, :func:`markdown_tables`) in ``out_dir`` (default: the grid's ``results_dir``,
    else its root); their paths, by table name and ``markdown``."""
    out = Path(out_dir) if out_dir is not None else (grid.results_dir or grid.root)
    tables = tables if tables is not None else grid_tables(grid)
    paths = {}
    for name, table in tables.items():
        paths[name] = write_bytes_atomic(out / f"{name}.csv", table.to_csv(index=False).encode())
    protocol = grid.protocol()
    paths["markdown"] = write_bytes_atomic(out / "tables.md", markdown_tables(
        tables, protocol.min_effect if protocol is not None else 0.2).encode())
    return paths
