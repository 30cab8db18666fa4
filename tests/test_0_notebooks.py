"""Every notebook in notebooks/ runs top to bottom in a fresh kernel (nbclient) without an error.

The committed notebooks keep their outputs for readers; this test executes a copy in memory and never writes
back. Each cell may take up to 300 s. Needs the ``test`` extra's nbformat, nbclient and ipykernel.
"""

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
except ImportError as error:
    pytestmark = pytest.mark.skip(reason=f"executing notebooks needs nbformat, nbclient and ipykernel "
                                         f"(pip install -e '.[test]'): {error}")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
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
