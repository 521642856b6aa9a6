"""Execute the notebooks in place and keep their outputs, so that a code host shows the plots
and results. Run after changing a notebook or the code it shows:

    python notebooks/execute.py                      # every notebook
    python notebooks/execute.py 01_quickstart.ipynb  # some

Each runs with an empty motojax cache (a temporary ``MOTOJAX_CACHE_DIR``), so the committed
outputs show what a first run shows, compile times included. Progress bars are kept as their
final state only.
"""

import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

import nbformat
from nbclient import NotebookClient

HERE = Path(__file__).resolve().parent


def execute(path: Path) -> None:
    """Run ``path`` top to bottom in its folder (python3 kernel) and write it back."""
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(
        nb,
        timeout=900,
        kernel_name="python3",
        record_timing=False,  # no per-cell timestamps: a rerun changes only what it shows
        resources={"metadata": {"path": str(path.parent)}},
    )
    client.execute()
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs = settle(cell.outputs)
    nbformat.write(nb, path)
    print(f"executed {path.name} ({path.stat().st_size / 1e3:.0f} kB)")


def settle(outputs: list) -> list:
    """Consecutive stream outputs of one stream merged, each line as a terminal would leave it
    (the text after its last carriage return: a tqdm bar's final state)."""
    merged: list = []
    for out in outputs:
        last = merged[-1] if merged else None
        if out.output_type == "stream" and last is not None and last.output_type == "stream":
            if last.name == out.name:
                last.text += out.text
                continue
        merged.append(out)
    for out in merged:
        if out.output_type == "stream":
            lines = re.sub(r"\r+\n", "\n", out.text).split("\n")
            out.text = "\n".join(line.rsplit("\r", 1)[-1] for line in lines)
    return merged


def main(names: list[str]) -> None:
    paths = [HERE / n for n in names] if names else sorted(HERE.glob("*.ipynb"))
    cache = tempfile.mkdtemp(prefix="motojax-notebooks-")
    os.environ["MOTOJAX_CACHE_DIR"] = cache  # the kernels inherit it
    try:
        for path in paths:
            execute(path)
    finally:
        shutil.rmtree(cache, ignore_errors=True)


if __name__ == "__main__":
    main(sys.argv[1:])
