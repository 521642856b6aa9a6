"""Docking success on seeded procedural problems: motojax ``solve_batch`` (one compiled call per
scene) against the navigation-stack baseline ``baselines.naive_standoff``.

Problems: every target of the 5 families for seeds 0-6 (103 problems), Stretch starting at
home at the origin. A problem succeeds when the answer is geometrically valid
(``result.feasible``: reach error <= reach_tol, clearance of the exact geometry >= min_clearance,
arm radius within [r_min, r_max]), as judged by the solver's own verification for both methods.
Where ``benchmarks.oracle`` has labelled the problems (``oracle-<backend>.json`` beside the
results), the summary also gives the solvable fraction and each method's success on them, and
on the problems shown solvable (the oracle's, and those either method answered feasibly by the
solver's verdict: a witness under the suite's own criterion, which may read up to voxel/2 + 2
mm more clearance than the reference the oracle labels with). A scene's
targets go in calls of ``PAD`` (one call for scenes of up to 4 targets, two for 5), padded with
repeats of the last target (not scored), so every call has one shape and one program.

Each feasible motojax answer is labelled by the path oracle (``benchmarks.paths``: does a
collision-free drive with the arm tucked from the start to the docking base exist, and can the
arm unfold there?) and its trajectory judged by the reference (``motojax_trajectory_ok_reference``:
every waypoint and three configurations between each pair clear, the last waypoint the answer);
``trajectory_ok_of_path_exists`` (the solver's own check) and
``trajectory_ok_reference_of_path_exists`` count only problems whose answer is feasible and whose
oracle finds a path (``path_exists_count`` of them).

    python -m benchmarks.docking_suite [--quick] [--out DIR]
"""

from __future__ import annotations

import json
import statistics
from collections import Counter
from collections.abc import Sequence
from typing import Any

import jax
import numpy as np

import motojax as mj
from benchmarks import common, paths, reference
from motojax import baselines, scenes

SEEDS = tuple(range(7))
PAD = 4  # the solver pads batches to a power of two: 4 fits most scenes (2-5 targets)
QUICK_FAMILIES = ("table_room", "counter_wall")
QUICK_SEEDS = (0,)
QUICK_PAD = 1  # one problem per call: the same program as solver_vs_scipy's quick solve
ROBOT = "stretch"


def padded(targets: np.ndarray, pad: int) -> list[np.ndarray]:
    """Chunks of ``pad`` targets, the last chunk padded with repeats of its last target."""
    chunks = []
    for i in range(0, len(targets), pad):
        chunk = targets[i : i + pad]
        fill = np.repeat(chunk[-1:], pad - len(chunk), axis=0)
        chunks.append(np.concatenate([chunk, fill], axis=0))
    return chunks


def solve_scene(scene: mj.Scene, targets: np.ndarray, config, pad: int, seed: int):
    """motojax answers for ``targets`` (n, 3), the wall seconds per problem (call seconds over
    the real problems in it) and the compile seconds."""
    robot = common.robot(ROBOT)
    results, seconds, compile_s = [], [], 0.0
    for i, chunk in enumerate(padded(targets, pad)):
        real = min(pad, len(targets) - i * pad)
        out = mj.solve_batch(robot, scene, chunk, config=config, seed=seed)[:real]
        results += out
        seconds += [out[0].stats["seconds"] / real] * real
        compile_s += out[0].stats["compile_seconds"]
    return results, seconds, compile_s


def _reason_kinds(reason: str) -> list[str]:
    return [k for k in ("reach", "clearance", "radius") if k in reason]


def run_scene(family: str, seed: int, quick: bool, voxel: float, pad: int):
    robot = common.robot(ROBOT)
    config = common.solver_config(quick)
    ps = common.procedural(family, seed)
    scene = common.scene(family, seed, voxel)
    ours, ours_s, compile_s = solve_scene(scene, ps.targets, config, pad, seed)
    obs, model = paths.obstacles(scene.points), reference.RobotModel(robot)
    start = robot.home().astype(np.float64)  # the problems' start: home at the origin
    rows = []
    for i, (name, target) in enumerate(zip(ps.target_names, ps.targets, strict=True)):
        naive = baselines.naive_standoff(robot, scene, mj.DockingProblem(target), config, seed=0)
        r = ours[i]
        rows.append({
            "family": family, "seed": seed, "target": name,
            "motojax_success": r.feasible, "naive_success": naive.feasible,
            "motojax_reach_cm": 100 * r.reach_error, "naive_reach_cm": 100 * naive.reach_error,
            "motojax_clear_cm": 100 * r.clearance, "naive_clear_cm": 100 * naive.clearance,
            "motojax_radius": r.radius, "naive_radius": naive.radius,
            "motojax_s": ours_s[i], "naive_s": naive.stats["seconds"],
            "naive_base_clear": naive.stats["base_clear"],
            "motojax_reason": r.reason, "naive_reason": naive.reason,
        } | paths.label_answer(
            robot, obs, start, r, target, config, feasible=r.feasible, model=model
        ))  # fmt: skip
    return rows, compile_s


def _warm_up_naive(job: tuple[str, int], voxel: float, config) -> None:
    """Compile the naive baseline's programs (pose check, arm search, verify) untimed."""
    target = common.procedural(*job).targets[0]
    scene = common.scene(*job, voxel)
    baselines.naive_standoff(common.robot(ROBOT), scene, mj.DockingProblem(target), config)


def family_rows(problems: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per family: counts, success fractions, medians."""
    rows = []
    for family in dict.fromkeys(p["family"] for p in problems):
        mine = [p for p in problems if p["family"] == family]
        rows.append({
            "family": family,
            "problems": len(mine),
            "success_motojax": sum(p["motojax_success"] for p in mine) / len(mine),
            "success_naive": sum(p["naive_success"] for p in mine) / len(mine),
            "reach_cm_motojax": statistics.median(p["motojax_reach_cm"] for p in mine),
            "reach_cm_naive": statistics.median(p["naive_reach_cm"] for p in mine),
            "clear_cm_motojax": statistics.median(p["motojax_clear_cm"] for p in mine),
            "clear_cm_naive": statistics.median(p["naive_clear_cm"] for p in mine),
            "s_per_problem_motojax": statistics.median(p["motojax_s"] for p in mine),
            "s_per_problem_naive": statistics.median(p["naive_s"] for p in mine),
        })  # fmt: skip
    return rows


def oracle_labels(out_dir) -> dict[tuple, dict[str, Any]]:
    """(family, seed, target) -> the oracle's row, from ``oracle-<backend>.json`` beside these
    results (``benchmarks.oracle``: solvable or not, independently of the annealer); empty
    when the oracle has not been run."""
    path = out_dir / f"oracle-{jax.default_backend()}.json"
    if not path.exists():
        return {}
    rows = json.loads(path.read_text())["rows"]
    return {(r["family"], r["seed"], r["target"]): r for r in rows}


def with_labels(problems: list[dict[str, Any]], labels: dict) -> None:
    """Each problem's ``solvable`` (None where the oracle has no label for it)."""
    for p in problems:
        row = labels.get((p["family"], p["seed"], p["target"]))
        p["solvable"] = None if row is None else bool(row["solvable"])
        p["oracle_reason"] = None if row is None else row["oracle_reason"]


def summarize(problems: list[dict[str, Any]], compile_s: float) -> dict[str, Any]:
    n = len(problems)
    out: dict[str, Any] = {
        "problems": n,
        "success_motojax": sum(p["motojax_success"] for p in problems) / n,
        "success_naive": sum(p["naive_success"] for p in problems) / n,
        "both": sum(p["motojax_success"] and p["naive_success"] for p in problems) / n,
        "motojax_only": sum(p["motojax_success"] and not p["naive_success"] for p in problems) / n,
        "naive_only": sum(p["naive_success"] and not p["motojax_success"] for p in problems) / n,
        "trajectory_ok_motojax": sum(p["motojax_trajectory_ok"] for p in problems) / n,
        "s_per_problem_motojax": statistics.median(p["motojax_s"] for p in problems),
        "s_per_problem_naive": statistics.median(p["naive_s"] for p in problems),
        "compile_seconds_motojax": compile_s,
    }
    for who in ("motojax", "naive"):
        kinds = Counter(k for p in problems for k in _reason_kinds(p[f"{who}_reason"]))
        out[f"failures_{who}"] = dict(kinds)
    labelled = [p for p in problems if p.get("solvable") is not None]
    solvable = [p for p in labelled if p["solvable"]]
    out |= paths.path_summary(problems, "motojax_success")
    out["labelled"] = len(labelled)
    out["solvable"] = len(solvable) / len(labelled) if labelled else None
    # A feasible answer of either method (by the solver's verdict, this suite's criterion)
    # witnesses a problem solvable under that criterion: "shown" counts those with the
    # oracle's solvable ones (labelled by the stricter reference).
    shown = [p for p in labelled if p["solvable"] or p["motojax_success"] or p["naive_success"]]
    out["solvable_count"] = len(solvable)
    out["solvable_shown_count"] = len(shown)
    out["solved_not_oracle_solvable"] = sum(p["motojax_success"] for p in labelled) - sum(
        p["motojax_success"] for p in solvable
    )
    for who in ("motojax", "naive"):
        hits = sum(p[f"{who}_success"] for p in solvable)
        out[f"success_{who}_of_solvable"] = hits / len(solvable) if solvable else None
        hits = sum(p[f"{who}_success"] for p in shown)
        out[f"success_{who}_of_solvable_shown"] = hits / len(shown) if shown else None
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = common.parse_args(__doc__, argv)
    quick = args.quick
    voxel = common.QUICK_VOXEL if quick else common.FULL_VOXEL
    families = QUICK_FAMILIES if quick else tuple(scenes.FAMILIES)
    seeds = QUICK_SEEDS if quick else SEEDS
    pad = QUICK_PAD if quick else PAD
    jobs = [(f, s) for f in families for s in seeds]
    _warm_up_naive(jobs[0], voxel, common.solver_config(quick))
    problems, compile_s = [], 0.0
    for family, seed in common.progress(jobs, "docking suite"):
        rows, c = run_scene(family, seed, quick, voxel, pad)
        problems += rows
        compile_s += c
    labels = oracle_labels(args.out)
    with_labels(problems, labels)
    config = {
        "oracle": f"labels from oracle-{jax.default_backend()}.json ({len(labels)} problems)",
        "robot": ROBOT,
        "families": list(families),
        "seeds": list(seeds),
        "batch_per_call": pad,
        "voxel_size": voxel,
        "grid_bounds": common.BOUNDS,
        "solver_config": common.solver_config(quick).__dict__,
        "naive": "standoff (r_min + r_max) / 2, 72 poses on the circle, arm search 5 x 2048",
        "start": "robot home at the origin",
        "success": "result.feasible (reach, clearance >= min_clearance, margin, region)",
        "warm_up": "naive baseline run once untimed; motojax compile reported apart",
        "paths": "on feasible answers: " + paths.describe(),
    }
    notes = (
        "Per-family rows; every problem is under `problems` in the JSON. motojax seconds per "
        "problem = one solve_batch call over the scene's targets / its number of targets."
    )
    return common.write_results(
        "docking_suite",
        args,
        config,
        family_rows(problems),
        summarize(problems, compile_s),
        notes=notes,
        extra={"problems": problems},
    )


if __name__ == "__main__":
    main()
