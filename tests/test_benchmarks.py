"""Smoke test of the benchmarks: ``python -m benchmarks.run --quick`` into a temporary
directory writes every result file with the required keys (no timing assertions)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCHMARKS = {
    "throughput": {"evals_per_s", "fk_per_s", "field_per_s"},
    "solver_vs_scipy": {
        "speedup_median", "feasible_rate_motojax", "feasible_rate_scipy", "cost_ratio_median",
    },
    "docking_suite": {"problems", "success_motojax", "success_naive"},
    "fk": set(),
    "scaling": {"peak_rss_10m_gb"},
}  # fmt: skip
KEYS = {"benchmark", "backend", "device", "date", "commit", "config", "rows", "summary"}


@pytest.mark.slow  # every benchmark's --quick run: about 100 s on 2 cores
def test_quick_benchmarks_write_results(tmp_path):
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks.run", "--quick", "--out", str(tmp_path)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    for name, summary_keys in BENCHMARKS.items():
        files = list(tmp_path.glob(f"{name}-*.json"))
        assert len(files) == 1, f"{name}: {sorted(p.name for p in tmp_path.iterdir())}"
        record = json.loads(files[0].read_text())
        assert KEYS <= set(record), f"{name}: missing {KEYS - set(record)}"
        assert record["benchmark"] == name and record["rows"], name
        assert record["config"]["quick"] is True
        assert "loadavg_1_5_15" in record["config"]["machine"]
        assert summary_keys <= set(record["summary"]), f"{name}: {set(record['summary'])}"
        assert files[0].with_suffix(".md").exists()


@pytest.mark.slow  # compiles seven small programs (about a minute on 2 cores)
def test_stages_profile_covers_every_stage(tmp_path):
    from benchmarks import stages

    record = stages.main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / f"stages-{record['backend']}.json").exists()
    by_stage = {(r["B"], r["stage"]): r for r in record["rows"]}
    for b in stages.QUICK_SIZES:
        for name in ("anneal", "anneal_step", "polish", "repair", "trajectory", "total"):
            assert by_stage[b, name]["seconds"] > 0, (b, name)
        # the whole program does at least the annealing's work
        assert by_stage[b, "anneal_step"]["seconds"] < by_stage[b, "total"]["seconds"]
        assert by_stage[b, "anneal"]["annealing_steps_mean"] >= 1


_TOY = """
import jax, jax.numpy as jnp

def first(x):
    return jnp.cumsum(jnp.sin(x) * 2.0)

def second(y):
    return jnp.sort(y)[::-1] + 1.0

@jax.jit
def toy(x):
    return second(first(x))

toy(jnp.arange(64.0)).block_until_ready()
"""


def test_compile_breakdown_attributes_kernels_to_the_functions_they_come_from(tmp_path):
    """The kernels of a toy program, compiled with XLA's dump on, land on the function whose
    code they run: the reversal and shift on ``second``, the cumulative sum on ``first``."""
    from benchmarks.compile_breakdown import OTHER, attribute

    script, dump = tmp_path / "toy.py", tmp_path / "dump"
    script.write_text(_TOY)
    env = {**os.environ, "XLA_FLAGS": f"--xla_dump_to={dump}", "JAX_PLATFORMS": "cpu"}
    subprocess.run([sys.executable, str(script)], env=env, check=True, timeout=300)
    stages = {("toy.py", "first"): "first", ("toy.py", "second"): "second"}
    parts = attribute(dump, program="jit_toy", stages=stages)
    assert parts["first"]["kernels"] >= 1 and parts["second"]["kernels"] >= 1, parts
    assert set(parts) <= {"first", "second", OTHER}, parts
    kernels = {p.name for p in dump.glob("*.jit_toy.*.ir-no-opt.ll")}
    assert sum(p["kernels"] for p in parts.values()) == len(kernels)
    assert all(p["ir_bytes"] > 0 for p in parts.values())
