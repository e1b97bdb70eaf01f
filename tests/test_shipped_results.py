"""The shipped results (``data/results/``) agree with themselves, with their protocols and with
the README (and docs/results.md), and a copy edited in any one file says which."""

import json
import re
import shutil

import pandas as pd
import pytest

from manipforce_lite.cli import main
from manipforce_lite.config import data_dir, repo_root
from manipforce_lite.grid import Grid
from manipforce_lite.hardware import load_hardware
from manipforce_lite.protocol import Protocol
from manipforce_lite.report import markdown_tables, reading_notes

RESULTS = data_dir() / "results"
SHIPPED = [p.parent for p in sorted(RESULTS.glob("**/manifest.json"))]
ARCHIVE = RESULTS / "retired" / "full_900000"
README_BLOCK = ("<!-- shipped full tables: begin -->", "<!-- shipped full tables: end -->")
NOTES_BLOCK = ("<!-- shipped reading notes: begin -->", "<!-- shipped reading notes: end -->")


def _grid(results, root) -> Grid:
    return Grid(Protocol.load(results / "protocol.json").spec(), root, results_dir=results)


@pytest.mark.parametrize("results", SHIPPED, ids=[p.name for p in SHIPPED])
def test_the_shipped_tables_are_those_of_the_shipped_summaries(results, tmp_path):
    manifest = json.loads((results / "manifest.json").read_text())
    grid = _grid(results, tmp_path)  # nothing local: the summaries alone
    assert manifest["report_seeds"] == [grid.spec.report_seeds()[0], grid.spec.report_seeds()[-1]]
    grid.verify()
    for name, cell in manifest["cells"].items():
        assert grid.marker(name)["provenance"]["commit"] == cell["commit"]
    # Every shipped grid is complete but the registered full one, whose summaries land as it runs.
    assert all(done for _, done in grid.status()) or results == RESULTS / "full"
    tables = grid.tables()
    if not (results / "tables.md").exists():  # no report trial has run yet
        assert not any(len(table) for table in tables.values())
        return
    assert (results / "tables.md").read_text() == markdown_tables(tables, grid.protocol().min_effect)
    for name, table in tables.items():
        shipped = (results / f"{name}.csv").read_text().splitlines()
        assert shipped == table.to_csv(index=False).splitlines(), f"{results / name}.csv"


def test_the_archive_is_registered_after_the_fact_on_retired_seeds_and_says_so():
    protocol = Protocol.load(ARCHIVE / "protocol.json")
    assert protocol.registered == "after the fact"
    assert protocol.spec().retired
    assert "seen before" in protocol.note
    manifest = json.loads((ARCHIVE / "manifest.json").read_text())
    assert len(manifest["commits"]) > 1  # its cells ran at many commits, and the manifest lists them all
    # The next grids are registered before they run, each on a block of its own that no run has touched.
    starts = set()
    for profile in ("smoke", "quick", "full"):
        registered = Protocol.load(RESULTS / profile / "protocol.json")
        assert registered.registered == "before"
        assert not registered.spec().retired
        starts.add(registered.spec().report_start)
    assert len(starts) == 3


def test_no_shipped_success_felt_more_than_the_sensor_carries():
    """A success's peak load on the sensor within its rated range: measured where the trials
    recorded it, else bounded by the compensated contact force plus the tool's weight."""
    rated = load_hardware().ft_sensor
    tool_weight_n = 9.81 * (load_hardware().tool.mass_kg + 0.1)
    for path in sorted(RESULTS.glob("**/trials/*.csv")):
        trials = pd.read_csv(path)
        won = trials[trials["success"].astype(bool)]
        if "peak_sensor_force_n" in trials:
            assert (won["peak_sensor_force_n"] <= rated.rated_force_n).all(), path
            assert (won["peak_sensor_torque_nm"] <= rated.rated_torque_nm).all(), path
        else:
            assert (won["peak_force_n"] + tool_weight_n <= rated.rated_force_n).all(), path


def _block(text: str, markers: tuple[str, str]) -> str:
    begin, end = (text.index(marker) for marker in markers)
    return text[begin + len(markers[0]):end].strip()


def test_the_readme_shows_the_shipped_full_tables_and_the_results_page_the_facts_it_reads_them_by(tmp_path):
    readme = (repo_root() / "README.md").read_text()
    assert _block(readme, README_BLOCK) == (ARCHIVE / "tables.md").read_text().strip()
    text = (repo_root() / "docs" / "results.md").read_text()
    assert _block(text, NOTES_BLOCK) == reading_notes(_grid(ARCHIVE, tmp_path)).strip()
    # Its reading of them quotes no number of its own: a pooled number cannot be a seed's by accident.
    paragraphs = [p for p in text.split("\n\n") if p.startswith("Reading the tables")]
    assert len(paragraphs) == 6
    for paragraph in paragraphs:
        assert not re.search(r"\d", re.sub(r"Fig\. [78]", "", paragraph)), paragraph


def _tables(copy, tmp_path, capsys) -> tuple[int, str]:
    code = main(["grid", "--results", str(copy), "--root", str(tmp_path / "own"), "--tables"])
    out = capsys.readouterr()
    return code, out.out + out.err


def _edit_csv(path):
    trials = pd.read_csv(path)
    trials["success"] = True
    trials.to_csv(path, index=False)


@pytest.mark.parametrize("tamper, named", [
    (lambda d: _edit_csv(d / "gear_assembly" / "trials" / "rgb_only_seed0.csv"), "gear_assembly/trials/rgb_only_seed0.csv"),
    (lambda d: (d / "open_lid" / "trials" / "fmt_seed1.csv").unlink(), "open_lid/trials/fmt_seed1.csv"),
    (lambda d: shutil.copy(d / "open_lid" / "trials" / "fmt_seed1.csv", d / "open_lid" / "trials" / "fmt_seed3.csv"),
     "open_lid/trials/fmt_seed3.csv"),
    (lambda d: (d / "gear_assembly" / "done" / "trials_fmt_seed0.json").unlink(), "gear_assembly/done/trials_fmt_seed0.json"),
    (lambda d: (d / "gear_assembly" / "done" / "trials_fmt_seed0.json").write_text(
        (d / "gear_assembly" / "done" / "trials_fmt_seed0.json").read_text().replace('"result": "', '"result": "20/20 ')),
     "gear_assembly/done/trials_fmt_seed0.json"),
    (lambda d: (d / "lan_plug_insertion" / "done" / "blind.json").write_text("{"), "lan_plug_insertion/done/blind.json"),
    (lambda d: shutil.copy(d / "gear_assembly" / "done" / "trials_fmt_seed0.json",
                           d / "gear_assembly" / "done" / "trials_fmt_seed7.json"), "gear_assembly/done/trials_fmt_seed7.json"),
    (lambda d: shutil.copy(RESULTS / "full" / "protocol.json", d / "protocol.json"), "manifest.json"),
], ids=["edited csv", "deleted csv", "added csv", "deleted marker", "edited marker", "unreadable marker", "added marker",
        "another grid"])
def test_a_tampered_copy_of_the_shipped_results_names_the_file(tamper, named, tmp_path, capsys):
    copy = tmp_path / "results"
    shutil.copytree(ARCHIVE, copy)
    tamper(copy)
    code, out = _tables(copy, tmp_path, capsys)
    assert code != 0 and named in out, out
    assert "| gear_assembly |" not in out  # no table printed


@pytest.mark.xdist_group("untouched_archive")
def test_an_untouched_copy_prints_the_tables_and_the_commits(tmp_path, capsys):
    copy = tmp_path / "results"
    shutil.copytree(ARCHIVE, copy)
    code, out = _tables(copy, tmp_path, capsys)
    assert code == 0
    assert out.startswith((ARCHIVE / "tables.md").read_text())
    commits = json.loads((ARCHIVE / "manifest.json").read_text())["commits"]
    assert f"cells ran at {len(commits)} commits: " in out


def test_the_readmes_registered_grid_counts_are_the_shipped_tables():
    """Each count the README quotes for a task whose column of the registered ``full`` grid is
    complete ("<task>'s column is complete") is that table's."""
    readme = (repo_root() / "README.md").read_text()
    table = pd.read_csv(RESULTS / "full" / "table_i.csv").set_index(["task", "method"])
    labels = {"FMT": "fmt", "RGB-only": "rgb_only", "RGB + tracked pose": "rgb_proprio", "the expert": "expert"}
    checked = 0
    for task in table.index.get_level_values("task").unique():
        name = task.replace("_", " ").capitalize()
        match = re.search(rf"{name}'s column is complete.*?\n\n", readme, re.S)
        if match is None:
            continue
        paragraph = " ".join(match.group(0).split())
        for label, method in labels.items():
            row = table.loc[(task, method)]
            assert f"{label} {row.successes}/{row.trials}" in paragraph, (task, label)
            checked += 1
        blind = table.loc[(task, "blind")]
        assert re.search(rf"the blind script \(.*?\) {blind.successes}/{blind.trials}", paragraph), task
    assert checked  # gear assembly's column is complete and quoted
