"""The notebooks run top to bottom on CPU at their tiny size (nbclient), and are stored without outputs.

The kernels share the tests' persistent compilation cache (.jax_cache): the ablation notebook's
vmapped smoke step is the one tests/test_sweep.py compiles (K = 2, smoke.gin), and its evaluation the
rollout tests/test_evaluate.py compiles (4 robots, a 32 x 32 actor; episode length is not part of it)."""
from __future__ import annotations

import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
nbformat = pytest.importorskip("nbformat")


def test_notebooks_present_and_stripped():
    assert {p.name for p in NOTEBOOKS} >= {"reward_terms.ipynb", "reward_ablation.ipynb"}
    for p in NOTEBOOKS:
        nb = nbformat.read(p, as_version=4)
        for c in nb.cells:
            if c.cell_type == "code":
                assert c.outputs == [] and c.execution_count is None, f"{p.name}: commit it with outputs stripped"


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_tiny(path, monkeypatch):
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    for k, v in {"P2P_NOTEBOOK_SIZE": "tiny", "JAX_PLATFORMS": "cpu",
                 "JAX_COMPILATION_CACHE_DIR": str(ROOT / ".jax_cache"),
                 "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
                 "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}.items():
        monkeypatch.setenv(k, v)
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(path.parent)}})
    client.execute()  # raises CellExecutionError naming the cell on any failure
