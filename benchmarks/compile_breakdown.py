"""Where the docking program's compile goes: its XLA:CPU kernels by solver stage.

XLA:CPU compiles each kernel of a program (a fusion, a dot, ...) as a module of its own through
LLVM, so a stage's share of the kernels, and of their LLVM IR, is about its share of the compile
(compile-cpu-ba8a0b8.json: the Stretch's first solve took 32.7 CPU-s, tracing included, for
its 720 kernels). Unlike the seconds, which vary by +-2 s between runs on a shared VM, the
counts do not vary: they say whether a change to the program makes it smaller to compile.

Each robot compiles the docking program (its two halves) once with XLA's MLIR fusion emitters
(``fast_compile=False``; the default's older loop emitter partitions the same program into
fewer, larger kernels, most without the stack frames that name a stage), in the compile
benchmark's subprocess with XLA dumping the program (``--xla_dump_to``, a temporary
directory); each kernel is attributed to the innermost solver stage on the Python stack of its
root instruction (the dump's stack frames).

    python -m benchmarks.compile_breakdown [--quick] [--out DIR]
"""

from __future__ import annotations

import collections
import os
import re
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from benchmarks import common
from benchmarks import compile as compile_benchmark

# the docking program's two halves (solver.batching), compiled side by side
PROGRAMS = ("jit_search_many", "jit_drive_many")
# (file, function) -> stage; the innermost frame that matches names the kernel's stage
STAGES = {
    ("touch.py", "place"): "anneal: touch placement",
    ("stages.py", "looks_feasible"): "anneal: looks_feasible",
    ("stages.py", "anneal"): "anneal",
    ("stages.py", "polish"): "polish",
    ("stages.py", "verify"): "judge: verify",
    ("stages.py", "repair"): "judge: repair",
    ("stages.py", "judge"): "judge",
    ("path.py", "plan"): "trajectory: floor plan",
    ("trajectory.py", "stand_off"): "trajectory: stand-off",
    ("objective.py", "judged_clearances"): "trajectory: judged clearances",
    ("trajectory.py", "trajectory.<locals>.search.<locals>.explore"): "trajectory: proposals",
    ("trajectory.py", "trajectory.<locals>.pick_clear_move"): "trajectory: pick",
    ("trajectory.py", "trajectory"): "trajectory",
}
OTHER = "unattributed (batching, kernels without a stack)"


def _section(hlo: str, name: str) -> list[str]:
    """The lines of one of the dump's tables (FileNames, FunctionNames, ...)."""
    match = re.search(rf"^{name}\n(.*?)(?:\n\n|\Z)", hlo, re.M | re.S)
    return match.group(1).splitlines() if match else []


def stacks(hlo: str) -> dict[str, list[tuple[str, str]]]:
    """instruction name -> its Python stack, innermost first, as (file name, function) pairs,
    from an optimised HLO dump's stack-frame tables."""
    files = {
        int(line.split()[0]): Path(line.split(None, 1)[1].strip('"')).name
        for line in _section(hlo, "FileNames")
    }
    funcs = {
        int(line.split()[0]): line.split(None, 1)[1].strip('"')
        for line in _section(hlo, "FunctionNames")
    }
    locs = {}
    for line in _section(hlo, "FileLocations"):
        m = re.search(r"file_name_id=(\d+) function_name_id=(\d+)", line)
        locs[int(line.split()[0])] = (files[int(m.group(1))], funcs[int(m.group(2))])
    frames = {}
    for line in _section(hlo, "StackFrames"):
        m = re.search(r"file_location_id=(\d+) parent_frame_id=(\d+)", line)
        frames[int(line.split()[0])] = (int(m.group(1)), int(m.group(2)))

    def walk(frame):
        out, seen = [], set()
        # a parent id is one above the id the table prints its frame under (read off stacks
        # of known call chains in jax 0.10's dumps)
        while frame in frames and frame not in seen:
            seen.add(frame)
            loc, parent = frames[frame]
            out.append(locs[loc])
            frame = parent - 1
        return out

    found = {
        m.group(1): walk(int(m.group(2)))
        for m in re.finditer(r"^\s*(?:ROOT )?%([\w.\-]+) = .*?stack_frame_id=(\d+)", hlo, re.M)
    }
    # an instruction without a stack of its own (XLA's rewrites drop some: the dots) takes
    # that of the nearest operand, breadth first, that has one
    operands = {
        m.group(1): re.findall(r"%([\w.\-]+)", m.group(2))
        for m in re.finditer(r"^\s*(?:ROOT )?%([\w.\-]+) = [^(]*\((.*?)\)", hlo, re.M)
    }
    for name in operands:
        todo, seen = [name], set()
        while todo and name not in found:
            other = todo.pop(0)
            if other in seen:
                continue
            seen.add(other)
            if other in found:
                found[name] = found[other]
            todo += operands.get(other, [])
    return found


def attribute(dump: Path, program: str, stages: dict = STAGES) -> dict[str, dict]:
    """stage -> {"kernels", "ir_bytes"} for the kernels of ``program`` in the XLA:CPU dump
    directory ``dump`` (one ``*.ir-no-opt.ll`` file per kernel)."""
    texts = sorted(dump.glob(f"*.{program}.cpu_after_optimizations.txt"))
    if not texts:
        raise FileNotFoundError(f"no optimised HLO of {program} in {dump}")
    by_name = stacks(texts[-1].read_text())
    prefix = texts[-1].name.split(f".{program}.")[0]
    out = collections.defaultdict(lambda: {"kernels": 0, "ir_bytes": 0})
    for path in dump.glob(f"{prefix}.{program}.*.ir-no-opt.ll"):
        name = path.name[len(f"{prefix}.{program}.") : -len(".ir-no-opt.ll")]
        name = name.removeprefix("__compute_module_").removesuffix("_kernel_module")
        name = name.removesuffix("_elemental").removesuffix("_computation")
        stage = next((stages[f] for f in by_name.get(name, []) if f in stages), OTHER)
        out[stage]["kernels"] += 1
        out[stage]["ir_bytes"] += path.stat().st_size
    return dict(out)


def measure(name: str, quick: bool) -> list[dict]:
    with tempfile.TemporaryDirectory(prefix="motojax-xla-dump-") as dump:
        env = common.subprocess_env() | {
            "MOTOJAX_CACHE_DIR": "off",
            "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_dump_to={dump}".strip(),
            "JAX_PLATFORMS": "cpu",
        }
        # the compile benchmark's solves with XLA's fusion emitters (fast_compile=False): the
        # default's older loop emitter drops most kernels' stack frames, which name the stages
        flags = ["1" if quick else "0", str(compile_benchmark.HOLONOMIC), "0"]
        subprocess.run(
            [sys.executable, "-c", compile_benchmark.CHILD, name, *flags],
            env=env,
            check=True,
            capture_output=True,
            text=True,
        )
        parts = collections.defaultdict(lambda: {"kernels": 0, "ir_bytes": 0})
        for program in PROGRAMS:
            for stage, p in attribute(Path(dump), program).items():
                for key in p:
                    parts[stage][key] += p[key]
    parts = dict(sorted(parts.items(), key=lambda kv: -kv[1]["ir_bytes"]))
    total = {key: sum(p[key] for p in parts.values()) for key in ("kernels", "ir_bytes")}
    return [
        {
            "robot": name,
            "stage": stage,
            "kernels": p["kernels"],
            "ir_kb": round(p["ir_bytes"] / 1e3),
            "kernel_share": round(p["kernels"] / total["kernels"], 3),
            "ir_share": round(p["ir_bytes"] / total["ir_bytes"], 3),
        }
        for stage, p in [*parts.items(), ("total", total)]
    ]


def main(argv: Sequence[str] | None = None) -> dict:
    args = common.parse_args(__doc__, argv)
    rows = []
    for name in common.progress(("stretch", "holonomic_arm"), "compile breakdown"):
        rows += measure(name, args.quick)
    summary = {}
    for r in rows:
        if r["stage"] == "total":
            summary[f"{r['robot']}_kernels"] = r["kernels"]
            summary[f"{r['robot']}_ir_kb"] = r["ir_kb"]
        elif r["stage"].startswith("trajectory"):
            key = f"{r['robot']}_trajectory_kernel_share"
            summary[key] = round(summary.get(key, 0.0) + r["kernel_share"], 3)
    config = {
        "solver": "defaults" if not args.quick else "quick (16 x 32, 10 steps)",
        "attribution": "innermost solver stage on the stack of each kernel's root instruction",
    }
    columns = ["robot", "stage", "kernels", "ir_kb", "kernel_share", "ir_share"]
    return common.write_results("compile_breakdown", args, config, rows, summary, columns=columns)


if __name__ == "__main__":
    main()
