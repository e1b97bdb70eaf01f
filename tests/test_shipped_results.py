"""The shipped results (``data/results/<profile>/``) agree with themselves and with the README."""

import json

import pytest

from manipforce_lite.config import data_dir, get_profile, repo_root
from manipforce_lite.grid import Grid, GridSpec
from manipforce_lite.report import markdown_tables

SHIPPED = [p.parent for p in sorted((data_dir() / "results").glob("*/manifest.json"))]
README_BLOCK = ("<!-- shipped full tables: begin -->", "<!-- shipped full tables: end -->")


@pytest.mark.parametrize("results", SHIPPED, ids=[p.name for p in SHIPPED])
def test_the_shipped_tables_are_those_of_the_shipped_summaries(results, tmp_path):
    manifest = json.loads((results / "manifest.json").read_text())
    spec = GridSpec.from_profile(get_profile(manifest["profile"]))
    assert manifest["report_seeds"] == [spec.report_seeds()[0], spec.report_seeds()[-1]]
    grid = Grid(spec, tmp_path, results_dir=results)  # nothing local: the summaries alone
    for name in manifest["cells"]:
        assert grid.marker(name) is not None, f"{results}: the manifest lists {name} without its marker"
    tables = grid.tables()
    assert (results / "tables.md").read_text() == markdown_tables(tables)
    for name, table in tables.items():
        shipped = (results / f"{name}.csv").read_text().splitlines()
        assert shipped == table.to_csv(index=False).splitlines(), f"{results / name}.csv"


def test_the_readme_shows_the_shipped_full_tables():
    text = (repo_root() / "README.md").read_text()
    begin, end = (text.index(marker) for marker in README_BLOCK)
    block = text[begin + len(README_BLOCK[0]):end].strip()
    assert block == (data_dir() / "results" / "full" / "tables.md").read_text().strip()
