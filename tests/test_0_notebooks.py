"""Every notebook in notebooks/ runs top to bottom in a fresh kernel (nbclient) without an error (slow tier:
``notebook``), and, in the fast tier, is a valid notebook whose code parses and names only what jaxwork has.

The committed notebooks keep their outputs for readers; the slow test executes a copy in memory and never
writes back. Each cell may take up to 300 s. Needs the ``test`` extra's nbformat, nbclient and ipykernel.
"""

import ast
import importlib
import importlib.util
import json
import os
import time
from pathlib import Path

import pytest
from conftest import BACKEND_LEVEL_0

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
CELL_TIMEOUT = 300  # s
# Run time outweighs compile time in this one (scoring the dataset): measured alone, 100 s at XLA's default backend
# optimisation, 107 s at the suite's level 0 (conftest.py). 02_refinement is compile-bound (its refinement step
# compiles in 53 s at the default level): 147 s at level 0 against 226 s at the default, measured alone.
RUN_TIME_BOUND = ("03_evaluation.ipynb",)

try:
    import ipykernel  # noqa: F401  (the kernel nbclient starts)
    import nbclient
    import nbformat
    missing = None
except ImportError as error:
    missing = pytest.mark.skip(reason=f"executing notebooks needs nbformat, nbclient and ipykernel "
                                      f"(pip install -e '.[test]'): {error}")


def _code_cells(path):
    return ["\n".join(line for line in "".join(cell["source"]).splitlines() if not line.lstrip().startswith(("%", "!")))
            for cell in json.loads(path.read_text())["cells"] if cell["cell_type"] == "code"]


def test_notebooks_parse_and_name_only_what_jaxwork_has():
    """Fast: each notebook is nbformat 4 (validated where nbformat is installed), every code cell parses, and
    every ``jw.NAME`` (``import jaxwork as jw``) and ``from jaxwork.MODULE import NAME`` exists: a renamed
    library name shows here, long before the slow tier executes the notebooks."""
    import jaxwork

    assert len(NOTEBOOKS) >= 4, NOTEBOOKS
    for path in NOTEBOOKS:
        if missing is None:
            nbformat.validate(nbformat.read(path, as_version=4))
        cells = _code_cells(path)
        assert cells, f"{path.name} has no code"
        aliases, names = set(), []
        for source in cells:
            tree = ast.parse(source, filename=path.name)  # a SyntaxError names the notebook
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    aliases |= {a.asname or a.name for a in node.names if a.name == "jaxwork"}
                elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "jaxwork":
                    module = importlib.import_module(node.module)
                    names += [(module, a.name) for a in node.names]
                elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
                    names.append((jaxwork, node.attr))
        assert names, f"{path.name} uses nothing from jaxwork"
        absent = [f"{module.__name__}.{name}" for module, name in names
                  if not hasattr(module, name) and importlib.util.find_spec(f"{module.__name__}.{name}") is None]
        assert not absent, f"{path.name} uses names jaxwork does not have: {absent}"


@pytest.mark.notebook
@pytest.mark.parametrize("path", [pytest.param(p, marks=missing) if missing else p for p in NOTEBOOKS],
                         ids=lambda p: p.name)
def test_notebook_executes_without_error(path, monkeypatch):
    if path.name in RUN_TIME_BOUND:  # the kernel inherits the environment
        monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", "").replace(BACKEND_LEVEL_0, "").strip())
    notebook = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(notebook, timeout=CELL_TIMEOUT, kernel_name="python3",
                                     resources={"metadata": {"path": str(path.parent)}})
    start = time.perf_counter()
    client.execute()  # raises CellExecutionError (the failing cell and its traceback) on any error
    print(f"\n{path.name}: executed in {time.perf_counter() - start:.0f} s")
    errors = [out for cell in notebook.cells if cell.cell_type == "code" for out in cell.get("outputs", [])
              if out.get("output_type") == "error"]
    assert not errors, errors
