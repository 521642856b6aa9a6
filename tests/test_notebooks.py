"""The notebooks execute top to bottom (nbclient, python3 kernel) and are committed executed,
outputs kept (``python notebooks/execute.py`` regenerates them), so a code host shows their plots
and results. 02 compiles two docking programs (with and without its cost term): marked slow."""

import json
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
NAMES = (
    "01_quickstart.ipynb",
    "02_custom_cost_term.ipynb",
    "03_benchmarks.ipynb",
    "04_views_to_docking.ipynb",
)


def execute(name: str, monkeypatch=None, **env) -> nbformat.NotebookNode:
    """Run the notebook in its own folder; ``env`` variables reach the kernel."""
    if monkeypatch is not None:
        for key, value in env.items():
            monkeypatch.setenv(key, value)
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    client = NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}
    )
    client.execute()
    return nb


def outputs_text(nb) -> str:
    parts = []
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            parts.append(out.get("text", "") + str(out.get("data", {}).get("text/plain", "")))
    return "\n".join(parts)


def images(nb) -> int:
    return sum("image/png" in out.get("data", {}) for c in nb.cells for out in c.get("outputs", []))


COMMITTED_IMAGES = {"01_quickstart.ipynb": 2, "02_custom_cost_term.ipynb": 4}
MAX_BYTES = 1_500_000  # small enough to read on a code host and to diff


@pytest.mark.parametrize("name", NAMES)
def test_committed_with_outputs(name):
    path = NOTEBOOKS / name
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    code = [cell for cell in nb.cells if cell.cell_type == "code"]
    counts = [cell.execution_count for cell in code]
    assert counts == list(range(1, len(code) + 1)), "execute top to bottom, in one run"
    kinds = [out.output_type for cell in code for out in cell.outputs]
    assert "error" not in kinds and kinds, name
    text = outputs_text(nb)
    assert "np.float64(" not in text and "Traceback" not in text
    assert images(nb) >= COMMITTED_IMAGES.get(name, 0)
    assert path.stat().st_size < MAX_BYTES


@pytest.mark.slow  # executes the quickstart notebook's solves: ~37 s
def test_quickstart_runs():
    nb = execute("01_quickstart.ipynb")
    text = outputs_text(nb)
    assert "feasible: True" in text and "np.float64(" not in text
    assert "docking.glb" in text and "result.json" in text
    assert images(nb) >= 2


@pytest.mark.slow
def test_custom_cost_term_runs():
    nb = execute("02_custom_cost_term.ipynb")
    assert "+ base_clearance" in outputs_text(nb)
    assert images(nb) >= 4


@pytest.mark.slow
def test_views_notebook_runs():
    nb = execute("04_views_to_docking.ipynb")
    assert images(nb) >= 3 and "Traceback" not in outputs_text(nb)


def test_benchmarks_notebook_runs_with_the_results_present():
    execute("03_benchmarks.ipynb")


def test_benchmarks_notebook_without_results(tmp_path, monkeypatch):
    nb = execute("03_benchmarks.ipynb", monkeypatch, MOTOJAX_BENCH_RESULTS=str(tmp_path))
    assert "no benchmark results" in outputs_text(nb)


def test_benchmarks_notebook_plots_results(tmp_path, monkeypatch):
    rows = [
        {"method": m, "batch": b, "candidates_per_s": b * k, "seconds": 1.0 / k}
        for m, k in (("motojax", 100.0), ("scipy", 1.0))
        for b in (1, 8, 64)
    ]
    result = {
        "benchmark": "throughput", "backend": "cpu", "device": "cpu", "date": "2025-01-01",
        "commit": "0" * 40, "config": {}, "rows": rows, "summary": {"speedup_vs_scipy": 100.0},
    }  # fmt: skip
    (tmp_path / "throughput-cpu.json").write_text(json.dumps(result))
    (tmp_path / "broken-cpu.json").write_text("{not json")
    nb = execute("03_benchmarks.ipynb", monkeypatch, MOTOJAX_BENCH_RESULTS=str(tmp_path))
    text = outputs_text(nb)
    assert "skipped broken-cpu.json" in text and "plotted 1 tables from 1" in text
    assert images(nb) >= 2  # the speedup bars and the curves
