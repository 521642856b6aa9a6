"""The fused collision kernel (``kernels.pallas_collision``) against the jnp path it replaces.

On the device: first the oracle check (each Pallas variant against ``kernels.costs.collision``
on fresh configurations, a batch that is not a multiple of the block, and gradients under
``vmap``), then evaluations/s at a batch that fills the card, float32, N_q = 128:

- ``kernel``: from precomputed inputs (world points, or body poses): the field read and hinge
  alone, over a few launch shapes;
- ``term``: the collision term from ``q`` (forward kinematics included);
- ``objective``: the solver's whole objective, jnp against the same objective with the
  collision term computed by the best Pallas variant.

Variants: ``points`` (world-frame points in, transform left to XLA), ``poses`` (body poses in,
transform fused), ``corners`` (poses, and each cell's eight corners packed as one 32-byte
record), and ``jnp_corners`` (the packed record read by XLA: the layout without Pallas).

    python -m benchmarks.pallas [--quick] [--out DIR]

``--quick`` runs small batches, in Pallas interpret mode off the GPU (a smoke test only).
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import motojax as mj
from benchmarks import common, throughput
from motojax.kernels import costs, fk
from motojax.kernels import field as field_lib
from motojax.kernels import pallas_collision as pc
from motojax.kernels import region as region_lib
from motojax.solver import objective as solver_objective

ROBOTS = ("stretch", "dual_piper")
SCENE = throughput.SCENE
GPU_BATCH = 1_048_576
QUICK_BATCH = 1024
CHECK_BATCH = 4099  # not a multiple of any block size
GRAD_BATCH = 64
# (mode, Config(block, chunk, num_warps)) launch shapes tried for the kernel alone
SHAPES = {
    "points": [(64, 8, 4)],
    "poses": [(64, 8, 4), (128, 8, 4), (256, 8, 8)],
    "corners": [(32, 8, 4), (64, 8, 4)],
}
TIME_BUDGET_S = 120.0  # launch-shape sweeps stop here, so the run ends inside its lease


# ---------------------------------------------------------------------- the pieces


def body_poses(robot: mj.Robot, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(rot (..., nb, 3, 3), pos (..., nb, 3)) of the robot's lean-FK bodies at ``q`` (..., dof):
    what ``Robot.kinematics`` places the query points with."""

    def one(qi):
        pos, rot = fk.forward(robot.fk_tree, robot.qpos(qi))
        return jnp.stack(rot), jnp.stack(pos)

    lead = q.shape[:-1]
    rot, pos = jax.vmap(one)(q.reshape(-1, q.shape[-1]))
    return rot.reshape(lead + rot.shape[1:]), pos.reshape(lead + pos.shape[1:])


def jnp_corner_sample(fld: field_lib.Field, corners: jax.Array, p: jax.Array) -> jax.Array:
    """``field.sample`` reading each cell's packed eight corners as one (..., 8) row."""
    nx, ny, nz = fld.values.shape
    u = (p - fld.origin) / fld.voxel_size
    upper = jnp.array([nx - 1, ny - 1, nz - 1], u.dtype)
    inside = jnp.all((u >= 0.0) & (u <= upper), axis=-1)
    i0 = jnp.clip(jnp.floor(u), 0.0, upper - 1.0)
    frac = jnp.clip(u - i0, 0.0, 1.0)[..., None, :]
    i = i0.astype(jnp.int32)
    cell = (i[..., 0] * (ny - 1) + i[..., 1]) * (nz - 1) + i[..., 2]
    bits = np.array([[c >> 2 & 1, c >> 1 & 1, c & 1] for c in range(8)], bool)
    w = jnp.prod(jnp.where(bits, frac, 1.0 - frac), axis=-1)
    return jnp.where(inside, jnp.sum(w * corners[cell], axis=-1), fld.far)


def hinge(d: jax.Array, p: jax.Array, target, eps0, contact_radius) -> jax.Array:
    """The collision term's hinge sum from distances ``d`` (..., N) at points ``p``."""
    away = costs.safe_norm(p - target) > contact_radius
    return jnp.sum(jnp.where(away, jax.nn.relu(eps0 - d), 0.0), axis=-1)


class Setup:
    """One robot's problem on the device: scene field, packed corners, traced problem."""

    def __init__(self, name: str, quick: bool):
        self.name = name
        self.robot = common.robot(name)
        self.config = common.full_solver_config()
        voxel = common.QUICK_VOXEL if quick else common.FULL_VOXEL
        self.scene = common.scene(*SCENE, voxel)
        self.problem = mj.DockingProblem(common.procedural(*SCENE).targets[0])
        prepared = mj.prepare(self.robot, self.scene, self.problem, self.config)
        self.p, self.static = prepared.inputs, prepared.static
        self.field = self.scene.field
        self.corners = jax.jit(pc.pack_corners)(self.field)
        self.segments = self.robot.query_segments

    def q(self, n: int, seed: int) -> jax.Array:
        return jax.device_put(
            throughput.search_box_samples(self.robot, self.problem, self.config, n, seed)
        )

    def args(self) -> tuple:
        """Traced inputs every measured function takes: field, corners, problem."""
        return self.field, self.corners, self.p


# ---------------------------------------------------------------------- measured functions


def term_fn(s: Setup, variant: str, cfg: pc.Config | None) -> Callable:
    """``(fld, corners, p, q) -> (B,)`` the weight-1 collision term from ``q`` (FK included)."""
    return jax.jit(_term(s, variant, cfg))


def _term(s: Setup, variant: str, cfg: pc.Config | None) -> Callable:
    robot, segments = s.robot, s.segments

    def fn(fld, corners, p, q):
        eps0, cr = p.params.eps0, p.params.contact_radius
        if variant == "jnp":
            pts = robot.kinematics(q).points
            return hinge(field_lib.sample(fld, pts) - p.point_radii, pts, p.target, eps0, cr)
        if variant == "jnp_corners":
            pts = robot.kinematics(q).points
            d = jnp_corner_sample(fld, corners, pts) - p.point_radii
            return hinge(d, pts, p.target, eps0, cr)
        if variant == "points":
            pts = robot.kinematics(q).points
            return pc.collision_from_points(pts, p.point_radii, fld, p.target, eps0, cr, cfg)
        rot, pos = body_poses(robot, q)
        packed = corners if variant == "corners" else None
        return pc.collision_from_poses(
            rot, pos, segments, p.point_radii, fld, p.target, eps0, cr, packed, cfg
        )

    return fn


def kernel_fn(s: Setup, variant: str, cfg: pc.Config) -> Callable:
    """``(fld, corners, p, inputs) -> (B,)`` from precomputed points (jnp, points) or poses."""
    segments = s.segments

    def fn(fld, corners, p, inputs):
        eps0, cr = p.params.eps0, p.params.contact_radius
        if variant == "jnp":
            d = field_lib.sample(fld, inputs) - p.point_radii
            return hinge(d, inputs, p.target, eps0, cr)
        if variant == "jnp_corners":
            d = jnp_corner_sample(fld, corners, inputs) - p.point_radii
            return hinge(d, inputs, p.target, eps0, cr)
        if variant == "points":
            return pc.collision_from_points(inputs, p.point_radii, fld, p.target, eps0, cr, cfg)
        packed = corners if variant == "corners" else None
        return pc.collision_from_poses(
            *inputs, segments, p.point_radii, fld, p.target, eps0, cr, packed, cfg
        )

    return jax.jit(fn)


def objective_fn(s: Setup, variant: str | None, cfg: pc.Config) -> Callable:
    """``(fld, corners, p, q) -> total (B,)``: the solver's objective; with ``variant`` its
    collision term is the Pallas kernel's (same terms, same order, same weights)."""
    robot, static, segments = s.robot, s.static, s.segments

    def fn(fld, corners, p, q):
        ctx = solver_objective.context(robot, fld, p)
        if variant is None:
            return solver_objective.objective(static, p.params)(q, ctx)[0]
        w, prm = p.params.weights, p.params
        packed = corners if variant == "corners" else None

        def collision(qq, c):
            if variant == "points":
                pts = costs.kinematics_of(qq, c).points
                return w.collision * pc.collision_from_points(
                    pts, c.point_radii, c.field, c.target, prm.eps0, prm.contact_radius, cfg
                )
            rot, pos = body_poses(robot, qq)
            return w.collision * pc.collision_from_poses(
                rot, pos, segments, c.point_radii, c.field, c.target, prm.eps0,
                prm.contact_radius, packed, cfg,
            )  # fmt: skip

        objective = costs.compose(
            keypoint=costs.keypoint_distance(w.keypoint),
            collision=collision,
            smoothness=costs.smoothness(w.smoothness),
            margin=costs.margin(prm.r_min, prm.r_max, w.margin),
            region=region_lib.region_term(w.region, np.asarray(static.footprint)),
        )
        return objective(q, ctx)[0]

    return jax.jit(fn)


def grad_fn(s: Setup, variant: str, cfg: pc.Config) -> Callable:
    """``(fld, corners, p, q) -> (B, dof)``: the term's gradient per candidate under vmap, as
    the solver's local search takes it."""
    one = _term(s, variant, cfg)

    def fn(fld, corners, p, q):
        return jax.vmap(jax.grad(lambda qi: one(fld, corners, p, qi)))(q)

    return jax.jit(fn)


# ---------------------------------------------------------------------- measurement


def _error(a, b) -> dict[str, float]:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    scale = np.linalg.norm(b)
    return {
        "max_abs_err": float(np.max(np.abs(a - b))),
        "rel_l2_err": float(np.linalg.norm(a - b) / scale) if scale > 0 else 0.0,
        "ref_max": float(np.max(np.abs(b))),
        "finite": bool(np.all(np.isfinite(a))),
    }


def check_rows(s: Setup, variants: dict[str, pc.Config]) -> list[dict[str, Any]]:
    """Each variant against the jnp term at a ragged batch; the gradient under vmap."""
    rows = []
    q = s.q(CHECK_BATCH, seed=11)
    qg = s.q(GRAD_BATCH, seed=12)
    ref = term_fn(s, "jnp", pc.Config())(*s.args(), q)
    gref = grad_fn(s, "jnp", pc.Config())(*s.args(), qg)
    for variant, cfg in variants.items():
        row = {"robot": s.name, "variant": variant, "batch": CHECK_BATCH}
        try:
            row |= _error(term_fn(s, variant, cfg)(*s.args(), q), ref)
            if variant == "poses":  # one custom_jvp serves every variant
                g = _error(grad_fn(s, variant, cfg)(*s.args(), qg), gref)
                row["grad_rel_l2_err"] = g["rel_l2_err"]
        except Exception as exc:  # a variant that fails to build must not end the run
            row["error"] = _short(exc)
        rows.append(row)
    return rows


def _short(exc: Exception) -> str:
    traceback.print_exception(exc)
    return f"{type(exc).__name__}: {str(exc).splitlines()[0][:300] if str(exc) else ''}"


def _timed(s: Setup, kind: str, variant: str, cfg: pc.Config | None, fn, x, n, repeats):
    row = {"robot": s.name, "kind": kind, "variant": variant, "batch": n}
    if cfg is not None:
        row["launch"] = f"{cfg.block}x{cfg.chunk}/{cfg.num_warps}w"
    try:
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*s.args(), x))
        row["compile_s"] = time.perf_counter() - t0
        t = common.time_call(lambda: fn(*s.args(), x), repeats)
        row |= {"per_s": n / t["median_s"], "median_s": t["median_s"], "spread": t["spread"]}
    except Exception as exc:
        row["error"] = _short(exc)
    print(row, flush=True)  # as it comes: a run stopped at its limit still shows how far it got
    return row


def measure(s: Setup, n: int, repeats: int, shapes: dict, t_start: float) -> dict[str, Any]:
    """Kernel sweep over ``shapes`` (mode -> launch shapes), then term and objective rows at
    the best shape of each mode, for one robot."""
    q = s.q(n, seed=0)
    inputs = {
        "points": jax.jit(lambda q: s.robot.kinematics(q).points)(q),
        "poses": jax.jit(lambda q: body_poses(s.robot, q))(q),
    }
    rows, best = [], {}

    def over_budget():
        return time.perf_counter() - t_start > TIME_BUDGET_S

    base = {"interpret": jax.default_backend() != "gpu"}
    for variant in ("jnp", "jnp_corners"):
        x = inputs["points"]
        rows.append(_timed(s, "kernel", variant, None, kernel_fn(s, variant, None), x, n, repeats))
    for variant, launches in shapes.items():
        x = inputs["points" if variant == "points" else "poses"]
        for b, c, w in launches:
            if over_budget() and variant in best:
                break
            cfg = pc.Config(block=b, chunk=c, num_warps=w, **base)
            row = _timed(s, "kernel", variant, cfg, kernel_fn(s, variant, cfg), x, n, repeats)
            rows.append(row)
            if "per_s" in row and row["per_s"] > best.get(variant, (0.0, None))[0]:
                best[variant] = (row["per_s"], cfg)
    configs = {v: cfg for v, (_, cfg) in best.items()}
    for variant in ("jnp", "jnp_corners", *configs):
        cfg = configs.get(variant)
        rows.append(_timed(s, "term", variant, cfg, term_fn(s, variant, cfg), q, n, repeats))
    term_rows = [
        r for r in rows if r["kind"] == "term" and r["variant"] in configs and "per_s" in r
    ]
    reference = objective_fn(s, None, None)
    rows.append(_timed(s, "objective", "jnp", None, reference, q, n, repeats))
    if term_rows:
        top = max(term_rows, key=lambda r: r["per_s"])["variant"]
        fn = objective_fn(s, top, configs[top])
        rows.append(_timed(s, "objective", top, configs[top], fn, q, n, repeats))
        if "error" not in rows[-1]:
            err = _error(fn(*s.args(), q), reference(*s.args(), q))
            rows[-1]["rel_l2_err_vs_jnp"] = err["rel_l2_err"]
    return {"rows": rows, "configs": configs}


def summarize(rows: list[dict[str, Any]], checks: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in ROBOTS:
        suffix = "" if name == ROBOTS[0] else f"_{name}"
        mine = [r for r in rows if r["robot"] == name and "per_s" in r]
        for kind in ("kernel", "term", "objective"):
            for variant in ("jnp", "jnp_corners", "points", "poses", "corners"):
                got = [r["per_s"] for r in mine if r["kind"] == kind and r["variant"] == variant]
                if got:
                    out[f"{kind}_{variant}_per_s{suffix}"] = max(got)
        obj = [r for r in mine if r["kind"] == "objective"]
        if len(obj) == 2:
            out[f"objective_speedup{suffix}"] = obj[1]["per_s"] / obj[0]["per_s"]
            out[f"objective_variant{suffix}"] = obj[1]["variant"]
    good = [c for c in checks if "rel_l2_err" in c]
    out["oracle_max_rel_l2_err"] = max((c["rel_l2_err"] for c in good), default=None)
    out["oracle_max_abs_err"] = max((c["max_abs_err"] for c in good), default=None)
    grads = [c["grad_rel_l2_err"] for c in good if "grad_rel_l2_err" in c]
    out["grad_max_rel_l2_err"] = max(grads, default=None)
    out["variants_failed"] = sorted(
        {f"{c['robot']}:{c['variant']}" for c in checks if "error" in c}
    )
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = common.parse_args(__doc__, argv)
    t_start = time.perf_counter()
    on_gpu = jax.default_backend() == "gpu"
    n = QUICK_BATCH if args.quick or not on_gpu else GPU_BATCH
    repeats = 3 if args.quick else 7
    rows, checks, launches = [], [], {}
    shapes = {m: v[:1] for m, v in SHAPES.items()} if args.quick else SHAPES
    for name in common.progress(ROBOTS, "pallas"):
        s = Setup(name, args.quick)
        got = measure(s, n, repeats, shapes, t_start)
        shapes = {m: [(c.block, c.chunk, c.num_warps)] for m, c in got["configs"].items()}
        rows += got["rows"]
        launches[name] = {v: cfg._asdict() for v, cfg in got["configs"].items()}
        variants = {"points": pc.Config(interpret=not on_gpu)} | got["configs"]
        checks += check_rows(s, variants)
        record = _write(args, n, launches, rows, checks)  # each robot's results as they come
    return record


def _write(args, n: int, launches: dict, rows: list, checks: list) -> dict[str, Any]:
    config = {
        "robots": list(ROBOTS),
        "batch": n,
        "check_batch": CHECK_BATCH,
        "grad_batch": GRAD_BATCH,
        "num_query_points": 128,
        "dtype": "float32",
        "scene": f"{SCENE[0]} seed {SCENE[1]}, target 0",
        "voxel_size": common.QUICK_VOXEL if args.quick else common.FULL_VOXEL,
        "grid_bounds": common.BOUNDS,
        "interpret": jax.default_backend() != "gpu",
        "best_launch": launches,
        "timing": "median of repeats after one warm-up call, inputs on device",
    }
    notes = (
        "per_s: candidates per second. kernel: from precomputed world points (jnp, jnp_corners, "
        "points) or body poses (poses, corners); term: the collision term from q, FK included; "
        "objective: the solver's whole objective (jnp) and the same with the Pallas collision "
        "term. launch: block x chunk / warps. Checks: each variant against the jnp term."
    )
    sections = [
        ("Timings", rows, ["robot", "kind", "variant", "launch", "batch", "per_s", "median_s",
                           "spread", "compile_s", "rel_l2_err_vs_jnp", "error"]),
        ("Oracle check", checks, ["robot", "variant", "batch", "max_abs_err", "rel_l2_err",
                                  "grad_rel_l2_err", "ref_max", "finite", "error"]),
    ]  # fmt: skip
    return common.write_results(
        "pallas", args, config, rows, summarize(rows, checks), notes=notes,
        extra={"checks": checks}, sections=sections,
    )  # fmt: skip


if __name__ == "__main__":
    main()
