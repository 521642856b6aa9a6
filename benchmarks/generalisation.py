"""Docking on problems the defaults were not tuned on: scenes and robots written here.

Scenes (point clouds sampled here on box surfaces, not ``motojax.scenes``): a table, a counter by
a wall, a shelf and a cluttered table, with sizes, heights, positions and headings drawn from a
seed. Targets anywhere on a top surface (not only near an edge) or on a front face; the robot
starts on the far side of the furniture, facing away. Robots: Stretch-like variants built from
primitives here (base box, mast, a lift, a telescoping arm, a wrist yaw, a hand with a keypoint
site at the end of a finger that points down, so that it can touch a top surface with the hand
above it) with other link offsets, mast heights, arm lengths and margins.

Each problem is solved by ``mj.solve`` at its defaults and by SciPy's dual annealing on the same
objective (``baselines.scipy_dual_annealing``, maxfun 20,000), both answers judged by the
independent reference (``benchmarks.reference``), and labelled by the oracle
(``benchmarks.oracle.label``: 10^5 touch-manifold samples per problem). Where the reference
finds the motojax answer feasible, the path oracle (``benchmarks.paths``) labels whether a
collision-free drive with the arm tucked from the start to its docking base exists and the arm
can unfold there, and the reference judges its trajectory (``motojax_trajectory_ok_reference``:
every waypoint and three configurations between each pair clear, the last waypoint the answer);
``trajectory_ok_of_path_exists`` (the solver's own check) and
``trajectory_ok_reference_of_path_exists`` count only problems with a feasible answer and a path
(``path_exists_count`` of them).

    python -m benchmarks.generalisation [--quick] [--out DIR] [--limit-seconds S] [--samples N]
"""

from __future__ import annotations

import functools
import math
import statistics
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

import motojax as mj
from benchmarks import common, oracle, paths
from motojax import baselines

SCENES = 30  # two targets each: 60 problems
QUICK_SCENES = 1
TARGETS_PER_SCENE = 2
VARIANTS = 4
KINDS = ("table", "counter_wall", "shelf", "cluttered_table")
MAXFUN = 20_000
QUICK_MAXFUN = 300
SPACING = 0.01  # m, furniture surface points
WALL_SPACING = 0.03


# ---------------------------------------------------------------------- point clouds


def _face_grid(u: float, v: float, spacing: float) -> np.ndarray:
    """(n, 2) grid points covering a u x v rectangle centred on 0."""
    nu, nv = max(2, math.ceil(u / spacing) + 1), max(2, math.ceil(v / spacing) + 1)
    a, b = np.meshgrid(np.linspace(-u / 2, u / 2, nu), np.linspace(-v / 2, v / 2, nv))
    return np.stack([a.ravel(), b.ravel()], axis=1)


def box_points(size, centre, spacing: float = SPACING, bottom: bool = False) -> np.ndarray:
    """(n, 3) points on the faces of an axis-aligned box (size (3,), centre (3,)); the bottom
    face only when ``bottom``."""
    sx, sy, sz = size
    out = []
    for axis, (u, v) in enumerate(((sy, sz), (sx, sz), (sx, sy))):
        g = _face_grid(u, v, spacing)
        for sign in (-1.0, 1.0):
            if axis == 2 and sign < 0 and not bottom:
                continue
            p = np.zeros((len(g), 3))
            others = [i for i in range(3) if i != axis]
            p[:, others[0]], p[:, others[1]] = g[:, 0], g[:, 1]
            p[:, axis] = sign * size[axis] / 2
            out.append(p)
    return np.concatenate(out) + np.asarray(centre)


class Piece:
    """Furniture in its own frame: points (n, 3), and target candidates: top rectangles
    (x0, x1, y0, y1, z) and front faces (x0, x1, y, z0, z1), the front facing -y."""

    def __init__(self):
        self.parts: list[np.ndarray] = []
        self.tops: list[tuple] = []
        self.fronts: list[tuple] = []
        self.far_y = 0.0  # y of the far side (behind it), in the piece frame

    def box(self, size, centre, spacing=SPACING, top=False, front=False, bottom=False):
        self.parts.append(box_points(size, centre, spacing, bottom))
        (sx, sy, sz), (cx, cy, cz) = size, centre
        if top:
            self.tops.append((cx - sx / 2, cx + sx / 2, cy - sy / 2, cy + sy / 2, cz + sz / 2))
        if front:
            self.fronts.append((cx - sx / 2, cx + sx / 2, cy - sy / 2, cz - sz / 2, cz + sz / 2))

    def points(self) -> np.ndarray:
        return np.concatenate(self.parts)


def _table(rng, p: Piece, length: float, depth: float, height: float, top=True) -> None:
    t = rng.uniform(0.03, 0.05)
    p.box((length, depth, t), (0, 0, height - t / 2), top=top, front=True)
    leg = rng.uniform(0.04, 0.06)
    for sx in (-1, 1):
        for sy in (-1, 1):
            x, y = sx * (length / 2 - leg), sy * (depth / 2 - leg)
            p.box((leg, leg, height - t), (x, y, (height - t) / 2))
    p.far_y = depth / 2


def table(rng) -> Piece:
    p = Piece()
    _table(rng, p, rng.uniform(0.9, 1.6), rng.uniform(0.6, 1.0), rng.uniform(0.65, 0.85))
    return p


def counter_wall(rng) -> Piece:
    p = Piece()
    length, depth, height = rng.uniform(1.2, 2.4), rng.uniform(0.5, 0.7), rng.uniform(0.85, 0.95)
    p.box((length, depth, height), (0, 0, height / 2), top=True, front=True)
    gap = rng.uniform(0.0, 0.05)
    wall_y = depth / 2 + gap + 0.025
    wall = box_points((length + 1.5, 0.05, 2.0), (0, wall_y, 1.0), WALL_SPACING)
    p.parts.append(wall[wall[:, 1] < wall_y])  # only the face looking into the room
    if rng.random() < 0.5:  # an upper cabinet
        ch = rng.uniform(0.6, 0.8)
        p.box((length * 0.8, 0.35, ch), (0, depth / 2 - 0.175, rng.uniform(1.45, 1.6) + ch / 2))
    p.far_y = math.nan  # behind is the wall: start beside the counter instead
    return p


def shelf(rng) -> Piece:
    p = Piece()
    width, depth = rng.uniform(0.6, 1.0), rng.uniform(0.3, 0.45)
    levels = rng.integers(3, 5)
    height = rng.uniform(1.2, 1.8)
    t = 0.02
    for side in (-1, 1):
        p.box((t, depth, height), (side * (width / 2 + t / 2), 0, height / 2))
    p.box((width + 2 * t, t, height), (0, depth / 2 + t / 2, height / 2))
    zs = np.linspace(rng.uniform(0.15, 0.3), height - 0.01, levels)
    for z in zs:
        p.box((width, depth, t), (0, 0, z - t / 2), top=bool(z < 1.3), front=True)
    p.far_y = depth / 2 + t
    return p


def cluttered_table(rng) -> Piece:
    p = Piece()
    length, depth, height = rng.uniform(1.0, 1.6), rng.uniform(0.7, 1.0), rng.uniform(0.7, 0.8)
    _table(rng, p, length, depth, height, top=False)
    for _ in range(rng.integers(4, 8)):
        s = rng.uniform([0.06, 0.06, 0.05], [0.2, 0.2, 0.3])
        c = (
            rng.uniform(-length / 2 + 0.1, length / 2 - 0.1),
            rng.uniform(-depth / 2 + 0.1, depth / 2 - 0.1),
            height + s[2] / 2,
        )
        p.box(s, c, top=True, front=True)
    return p


BUILDERS = {
    "table": table,
    "counter_wall": counter_wall,
    "shelf": shelf,
    "cluttered_table": cluttered_table,
}


def _pose(points: np.ndarray, xy, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return points @ R.T + np.array([xy[0], xy[1], 0.0])


def make_scene(kind: str, seed: int) -> dict[str, Any]:
    """Points (N, 3), targets (k, 3) with names, starts (k, 3) base poses (x, y, yaw)."""
    rng = np.random.default_rng([seed, KINDS.index(kind)])
    piece = BUILDERS[kind](rng)
    xy, yaw = rng.uniform(-0.5, 0.5, 2), rng.uniform(-math.pi, math.pi)
    points = _pose(piece.points(), xy, yaw).astype(np.float32)
    tree = cKDTree(points[:, :2][points[:, 2] < 1.6])
    targets, names, starts = [], [], []
    kinds = (
        ["top", "front"] if piece.tops and piece.fronts else ["top" if piece.tops else "front"] * 2
    )
    for k in range(TARGETS_PER_SCENE):
        where = kinds[k % len(kinds)]
        if where == "top":
            x0, x1, y0, y1, z = piece.tops[rng.integers(len(piece.tops))]
            local = (rng.uniform(x0 + 0.03, x1 - 0.03), rng.uniform(y0 + 0.03, y1 - 0.03), z)
        else:
            x0, x1, y, z0, z1 = piece.fronts[rng.integers(len(piece.fronts))]
            lo = min(max(z0, 0.3), z1)  # not at the floor: no lift reaches there
            zz = rng.uniform(lo, z1) if z1 - lo > 0.06 else 0.5 * (lo + z1)
            local = (rng.uniform(x0 + 0.03, x1 - 0.03), y, zz)
        target = _pose(np.array([local]), xy, yaw)[0]
        targets.append(target)
        names.append(f"{where}{k}")
        starts.append(_far_start(rng, piece, local, xy, yaw, tree))
    return {
        "kind": kind,
        "seed": seed,
        "points": points,
        "targets": np.array(targets),
        "names": names,
        "starts": np.array(starts),
    }


def _far_start(rng, piece: Piece, local, xy, yaw: float, tree: cKDTree) -> np.ndarray:
    """A base pose (x, y, yaw) behind the furniture (beside it, for a counter by a wall),
    clear of every point below 1.6 m by 0.5 m horizontally, facing away from the target."""
    for _ in range(200):
        if math.isnan(piece.far_y):
            side = rng.choice([-1.0, 1.0])
            p = (side * rng.uniform(1.2, 1.8) + local[0], rng.uniform(-1.2, -0.5))
        else:
            p = (rng.uniform(-0.8, 0.8) + local[0], piece.far_y + rng.uniform(0.6, 1.0))
        w = _pose(np.array([[p[0], p[1], 0.0]]), xy, yaw)[0]
        if tree.query(w[:2])[0] >= 0.5 and np.all(np.abs(w[:2]) < 2.3):
            break
    heading = math.atan2(w[1] - xy[1], w[0] - xy[0])  # facing away from the furniture
    return np.array([w[0], w[1], heading])


# ---------------------------------------------------------------------- robots


def robot_mjcf(seed: int) -> str:
    """A Stretch-like robot from primitives, with link sizes and offsets drawn from ``seed``."""
    rng = np.random.default_rng([seed, 99])
    bx, by, bh = rng.uniform(0.15, 0.21), rng.uniform(0.14, 0.19), rng.uniform(0.06, 0.09)
    bz = 0.04 + bh  # clearance under the chassis
    mast_h, mw = rng.uniform(1.1, 1.45), rng.uniform(0.03, 0.045)
    mx, my = rng.uniform(-0.1, -0.03), rng.uniform(-0.06, 0.0)
    lift_lo = rng.uniform(0.12, 0.22)
    lift_range = mast_h - lift_lo - rng.uniform(0.05, 0.15)
    sleeve, travel = rng.uniform(0.22, 0.34), rng.uniform(0.4, 0.6)
    hand, wrist_drop = rng.uniform(0.1, 0.16), rng.uniform(0.03, 0.07)
    finger = rng.uniform(0.05, 0.08)  # points down, so that the tip can touch a top surface
    sx = rng.uniform(0.04, 0.09)  # arm offset in front of the mast
    tube = travel + 0.06
    return f"""
<mujoco model="variant{seed}">
  <compiler angle="radian" autolimits="true"/>
  <default><geom contype="1" conaffinity="1" density="400"/></default>
  <worldbody>
    <body name="bx">
      <joint name="base_x" type="slide" axis="1 0 0" range="-50 50"/>
      <inertial pos="0 0 0" mass="0.1" diaginertia="1e-3 1e-3 1e-3"/>
      <body name="by">
        <joint name="base_y" type="slide" axis="0 1 0" range="-50 50"/>
        <inertial pos="0 0 0" mass="0.1" diaginertia="1e-3 1e-3 1e-3"/>
        <body name="chassis">
          <joint name="base_yaw" type="hinge" axis="0 0 1" range="-3.14159265 3.14159265"/>
          <geom name="chassis" type="box" pos="0 0 {bz}" size="{bx} {by} {bh}"/>
          <geom name="column" type="box" pos="{mx} {my} {bz + bh + mast_h / 2}"
                size="{mw} {mw} {mast_h / 2}"/>
          <body name="carriage" pos="{mx} {my} {bz + bh + lift_lo}">
            <joint name="lift" type="slide" axis="0 0 1" range="0 {lift_range}"/>
            <geom name="carriage" type="box" pos="0 0 0" size="{mw + 0.02} {mw + 0.02} 0.045"/>
            <geom name="sleeve" type="box" pos="{sx} {-sleeve / 2} 0"
                  size="0.03 {sleeve / 2} 0.024"/>
            <body name="telescope" pos="{sx} 0 0">
              <joint name="extend" type="slide" axis="0 -1 0" range="0 {travel}"/>
              <geom name="tube" type="box" pos="0 {-sleeve + tube / 2} 0"
                    size="0.022 {tube / 2} 0.018"/>
              <body name="wrist" pos="0 {-sleeve - 0.02} 0">
                <joint name="wrist_yaw" type="hinge" axis="0 0 1" range="-1.5 4.5"/>
                <geom name="wrist" type="capsule" fromto="0 0 0 0 0 {-wrist_drop}" size="0.022"/>
                <geom name="hand" type="box" pos="0 {-hand / 2 - 0.01} {-wrist_drop}"
                      size="0.028 {hand / 2} 0.026"/>
                <geom name="finger" type="cylinder"
                      pos="0 {-hand - 0.01} {-wrist_drop - finger / 2}" size="0.012 {finger / 2}"/>
                <site name="tip" pos="0 {-hand - 0.01} {-wrist_drop - finger}"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <keyframe><key name="home" qpos="0 0 0 {0.3 * lift_range:.4f} 0 0"/></keyframe>
</mujoco>"""


@functools.cache
def variant(seed: int) -> mj.Robot:
    """Variant ``seed``'s robot; even seeds get the margin sampled from their workspace, odd
    ones an explicit (r_min, r_max) drawn inside it."""
    xml = robot_mjcf(seed)
    robot = mj.Robot.from_mjcf(xml, keypoint_sites=["tip"], name=f"variant{seed}")
    if seed % 2:
        rng = np.random.default_rng([seed, 7])
        lo, hi = robot.r_min, robot.r_max
        margin = (round(lo + rng.uniform(0.0, 0.1), 2), round(hi - rng.uniform(0.0, 0.1), 2))
        robot = mj.Robot.from_mjcf(
            xml, keypoint_sites=["tip"], margin=margin, name=f"variant{seed}"
        )
    return robot


def start_q(robot: mj.Robot, base: np.ndarray) -> np.ndarray:
    q = robot.home().astype(np.float64)
    q[:3] = base
    return q


# ---------------------------------------------------------------------- the benchmark


def problems(quick: bool) -> list[dict[str, Any]]:
    """(scene, variant) jobs; each holds ``TARGETS_PER_SCENE`` problems."""
    n = QUICK_SCENES if quick else SCENES
    return [
        {"kind": KINDS[s % len(KINDS)], "seed": s, "variant": (s // len(KINDS)) % VARIANTS}
        for s in range(n)
    ]


def solve_problem(robot, scene, obs, sampler, target, start, quick: bool, sizes: dict) -> dict:
    config = common.solver_config(quick)
    judge = oracle.make_judge(robot, obs.cloud, target, config)
    problem = mj.DockingProblem(target, start=start)
    ours = mj.solve(robot, scene, problem, config, seed=0)
    maxfun = QUICK_MAXFUN if quick else MAXFUN
    theirs = baselines.scipy_dual_annealing(robot, scene, problem, config, maxfun=maxfun, seed=0)
    lab = oracle.label(robot, scene, target, config, sampler=sampler, judge=judge, **sizes)
    row = {
        "solvable": lab["solvable"],
        "oracle_best_clear_cm": None
        if lab["best_clearance"] is None
        else 100 * lab["best_clearance"],
        "oracle_reason": lab["reason"],
        "oracle_s": lab["seconds"],
    }
    for who, r in (("motojax", ours), ("scipy", theirs)):
        v = oracle.judged_answer(judge, r)
        row |= {f"{who}_{k}": v[k] for k in v}
        row[f"{who}_clear_cm"] = 100 * v["clearance"]
        row[f"{who}_cost"] = r.cost
        row[f"{who}_evals"] = r.stats.get("evaluations")
    row |= paths.label_answer(
        robot, obs, start, ours, target, config, feasible=row["motojax_feasible"], model=judge.model
    )
    row["speedup"] = theirs.stats["seconds"] / ours.stats["seconds"]
    row["cost_ratio"] = ours.cost / theirs.cost if theirs.cost > 0 else None
    return row


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(rows)
    solvable = [r for r in rows if r["solvable"]]

    def rate(key, pool):
        return sum(bool(r[key]) for r in pool) / len(pool) if pool else None

    def med(key):
        vals = [r[key] for r in rows if r.get(key) is not None]
        return statistics.median(vals) if vals else None

    out = {"problems": n, "solvable": rate("solvable", rows), "solvable_count": len(solvable)}
    for who in ("motojax", "scipy"):
        out |= {
            f"feasible_rate_{who}": rate(f"{who}_feasible", rows),
            f"feasible_of_solvable_{who}": rate(f"{who}_feasible", solvable),
            f"own_verdict_rate_{who}": rate(f"{who}_own_feasible", rows),
            f"seconds_median_{who}": med(f"{who}_seconds"),
        }
    out |= paths.path_summary(rows, "motojax_feasible")
    out |= {
        "speedup_median": med("speedup"),
        "cost_ratio_median": med("cost_ratio"),
        "motojax_feasible_scipy_not": sum(
            r["motojax_feasible"] and not r["scipy_feasible"] for r in rows
        ),
        "scipy_feasible_motojax_not": sum(
            r["scipy_feasible"] and not r["motojax_feasible"] for r in rows
        ),
        "feasible_but_not_solvable": sum(
            (r["motojax_feasible"] or r["scipy_feasible"]) and not r["solvable"] for r in rows
        ),
    }
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = oracle.parse(argv, __doc__)
    quick = args.quick
    voxel = common.QUICK_VOXEL if quick else common.FULL_VOXEL
    sizes = oracle.sizes(args)
    jobs = problems(quick)
    samplers: dict[int, oracle.Sampler] = {}
    rows, t0, stopped = [], time.perf_counter(), False
    for j, job in enumerate(jobs):
        if args.limit_seconds and time.perf_counter() - t0 > args.limit_seconds:
            stopped = True
            break
        robot = variant(job["variant"])
        sampler = samplers.setdefault(job["variant"], oracle.Sampler(robot))
        sc = make_scene(job["kind"], job["seed"])
        scene = mj.Scene.from_points(sc["points"], voxel_size=voxel, bounds=common.BOUNDS)
        obs = paths.obstacles(scene.points)
        for k, (name, target) in enumerate(zip(sc["names"], sc["targets"], strict=True)):
            start = start_q(robot, sc["starts"][k])
            row = {
                "scene": job["kind"],
                "seed": job["seed"],
                "robot": robot.name,
                "target": name,
                "tk": target,
                "start": start[:3],
            }
            row |= solve_problem(robot, scene, obs, sampler, target, start, quick, sizes)
            rows.append(row)
            print(
                f"[generalisation {j + 1}/{len(jobs)}] {job['kind']} s{job['seed']} {robot.name} "
                f"{name}: solvable={row['solvable']} motojax={row['motojax_feasible']} "
                f"({row['motojax_seconds']:.2f} s) scipy={row['scipy_feasible']} "
                f"({row['scipy_seconds']:.2f} s) path={row['path_exists']} {row['oracle_reason']}",
                file=sys.stderr,
                flush=True,
            )
    summary = summarize(rows) | {"stopped_by_limit": stopped, "wall_s": time.perf_counter() - t0}
    config = {
        "scenes": "generated here: " + ", ".join(KINDS),
        "robots": {
            f"variant{v}": {"r_min": variant(v).r_min, "r_max": variant(v).r_max}
            for v in sorted({j["variant"] for j in jobs})
        },
        "targets_per_scene": TARGETS_PER_SCENE,
        "voxel_size": voxel,
        "grid_bounds": common.BOUNDS,
        "solver_config": common.solver_config(quick).__dict__,
        "scipy_maxfun": QUICK_MAXFUN if quick else MAXFUN,
        "oracle": sizes,
        "judge": "benchmarks.reference, min_clearance 0.02 m",
        "paths": "on answers the reference finds feasible: " + paths.describe(),
        "seed": 0,
    }
    columns = [
        "scene",
        "seed",
        "robot",
        "target",
        "solvable",
        "oracle_best_clear_cm",
        "motojax_feasible",
        "scipy_feasible",
        "motojax_clear_cm",
        "scipy_clear_cm",
        "motojax_seconds",
        "scipy_seconds",
        "speedup",
        "cost_ratio",
        "path_exists",
        "motojax_trajectory_ok",
        "motojax_trajectory_ok_reference",
        "oracle_reason",
        "path_reason",
    ]
    notes = (
        "feasible: the reference judge's verdict of each answer (own_feasible: the solver's "
        "own). speedup = SciPy seconds / motojax seconds (compile excluded); cost_ratio = "
        "motojax cost / SciPy cost on the same objective. solvable: the oracle's label."
    )
    return common.write_results(
        "generalisation", args, config, rows, summary, columns=columns, notes=notes
    )


if __name__ == "__main__":
    main()
