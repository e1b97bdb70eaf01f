import base64
import io
import re

import nbformat
import pytest
from PIL import Image

from manipforce_lite.book import build_book, notebook_title


def _executed_notebook(path, title, colour):
    png = io.BytesIO()
    Image.new("RGB", (4, 4), colour).save(png, format="PNG")
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_markdown_cell(f"# {title}\n\nWhat the chapter does, in a line.\n\nLearning goals: "
                                              "$\\mathbf g_{ft} = R^{ft}_{imu}\\,\\mathbf g_{imu}$, not `$HOME`; "
                                              "terms: [the glossary](../docs/glossary.md)."),
                nbformat.v4.new_code_cell("show()", outputs=[nbformat.v4.new_output(
                    "display_data", data={"image/png": base64.b64encode(png.getvalue()).decode()})])]
    nbformat.write(nb, str(path))
    return base64.b64encode(png.getvalue()).decode()


def test_the_book_has_a_page_per_notebook_with_its_figures_and_an_index(tmp_path):
    runs = tmp_path / "quick"
    (runs / "open_lid").mkdir(parents=True)
    first = _executed_notebook(runs / "01_gravity.ipynb", "01 · Gravity", (255, 0, 0))
    _executed_notebook(runs / "08_eval.ipynb", "08 · Evaluation", (0, 255, 0))
    _executed_notebook(runs / "open_lid" / "08_eval.ipynb", "08 · Evaluation", (0, 0, 255))
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "glossary.md").write_text("# Glossary\n\nSee [the deviations](deviations.md); $T_{ft}$ samples.\n")
    (docs / "deviations.md").write_text("# Deviations\n")
    index = build_book(runs, docs_dir=docs)
    pages = sorted(p.name for p in index.parent.iterdir())
    assert pages == ["01_gravity.html", "08_eval.html", "docs", "index.html", "open_lid__08_eval.html"]
    text = index.read_text()
    assert text.index("01 · Gravity") < text.index('08 · Evaluation</a>') < text.index("08 · Evaluation (open lid)")
    assert "What the chapter does, in a line." in text
    assert 'href="docs/glossary.html"' in text
    page = (index.parent / "01_gravity.html").read_text()
    assert f"data:image/png;base64,{first}" in page  # opens offline
    # Equations as MathML, code left alone, and nothing fetched from elsewhere.
    assert '<math display="inline" xmlns="http://www.w3.org/1998/Math/MathML"' in page
    assert "<code>$HOME</code>" in page
    assert not re.search(r"<script[^>]+src=\"https?:", page)
    assert "mathjax" not in page.lower()
    # The notebooks' links into docs/ reach the book's copies, and the copies link each other.
    assert 'href="docs/glossary.html"' in page
    glossary = (index.parent / "docs" / "glossary.html").read_text()
    assert 'href="deviations.html"' in glossary
    assert "<math" in glossary
    assert notebook_title(runs / "01_gravity.ipynb") == "01 · Gravity"
    with pytest.raises(ValueError, match="no executed notebooks"):
        build_book(tmp_path / "empty")


def test_a_formula_that_does_not_convert_is_named():
    from manipforce_lite.book import latex_to_mathml

    assert latex_to_mathml("cost `$x$` and $a$").startswith("cost `$x$` and <math")
    with pytest.raises(ValueError, match=r"formula \$a\^\$"):
        latex_to_mathml("broken $a^$")
