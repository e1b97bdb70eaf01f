import base64
import io

import nbformat
import pytest
from PIL import Image

from manipforce_lite.book import build_book, notebook_title


def _executed_notebook(path, title, colour):
    png = io.BytesIO()
    Image.new("RGB", (4, 4), colour).save(png, format="PNG")
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_markdown_cell(f"# {title}\n\nLearning goals."),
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
    index = build_book(runs)
    pages = sorted(p.name for p in index.parent.iterdir())
    assert pages == ["01_gravity.html", "08_eval.html", "index.html", "open_lid__08_eval.html"]
    text = index.read_text()
    assert text.index("01 · Gravity") < text.index('08 · Evaluation</a>') < text.index("08 · Evaluation (open lid)")
    assert f"data:image/png;base64,{first}" in (index.parent / "01_gravity.html").read_text()  # opens offline
    assert notebook_title(runs / "01_gravity.ipynb") == "01 · Gravity"
    with pytest.raises(ValueError, match="no executed notebooks"):
        build_book(tmp_path / "empty")
