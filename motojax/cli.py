"""The ``motojax`` command line: ``demo``, ``solve`` and ``bench``.

    motojax demo                                   # kitchen scene, no files needed
    motojax solve room.ply --target 0.8,1.2,0.75 --plot result.png
    motojax bench --quick

Exit status: 0 docked (feasible), 1 solved but infeasible (the reason is printed) or an
unexpected failure, 2 a bad argument or input. Bad arguments end with one line ``motojax:
error: <message>`` on stderr (add ``--debug`` for the traceback); they are caught before
anything compiles. Progress lines go to stderr (``--quiet`` turns them off). The first run
compiles the docking program (about a minute on a CPU); later runs load it, the scene's
distance field and the robot from motojax's cache (see ``motojax._cache``) in seconds.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any, NoReturn

import mujoco
import numpy as np

import motojax as mj
from motojax import _cache, solver
from motojax._progress import progress

log = logging.getLogger("motojax")

ROBOTS = ("stretch", "dual_piper")
DEMO_SCENE = "kitchen"
DEMO_TARGETS = ("fridge_handle_low", "counter_bottle2_side")  # preferred, in order
DEMO_SCENE_FILE = "scene.npy"  # readable without open3d
COMPILE_NOTE = "solving (a first run compiles the solver, ~1 min on a CPU; later ones load it)"
EXIT_CODES = "exit status: 0 feasible, 1 solved but infeasible (reason printed), 2 bad input"
_VALUE_OPTIONS = ("--target", "--start")  # options whose values may start with "-"


class UsageError(ValueError):
    """A bad command-line argument found after parsing (exit status 2)."""


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line: ``motojax: error: <message>``."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"motojax: error: {message} (see '{self.prog} --help')\n")
        raise SystemExit(2)


# ---------------------------------------------------------------------- argument parsing


def build_parser() -> argparse.ArgumentParser:
    """The ``motojax`` argument parser with its three subcommands."""
    parser = _Parser(
        prog="motojax",
        description="JAX-accelerated batch docking for mobile manipulation (MoTo, CoRL 2025): "
        "find a base pose (x, y, yaw) and arm joints so that the arm keypoint touches a "
        "target, without collision, keeping the arm's working margin.",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress lines on stderr")
    from motojax import pipeline

    sub = parser.add_subparsers(dest="command", metavar="{demo,solve,dock-views,bench,serve}")
    _add_demo(sub)
    _add_solve(sub)
    pipeline.add_parser(sub)
    _add_bench(sub)
    _add_serve(sub)
    return parser


def _common(p: argparse.ArgumentParser) -> None:
    # SUPPRESS keeps the values given before the subcommand (``motojax --debug solve ...``)
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="tracebacks")
    p.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS)
    p.add_argument(
        "-q", "--quiet", action="store_true", default=argparse.SUPPRESS, help="no progress lines"
    )


class _DemoHelp(argparse.HelpFormatter):
    """Fills ``{targets}`` and ``{default_target}`` in help texts when help is printed (the
    kitchen is generated only then, not on every start)."""

    def _get_help_string(self, action) -> str:
        text = action.help or ""
        if "{targets}" in text:
            names = mj.scenes.generate(DEMO_SCENE, 0).target_names
            text = text.format(targets=", ".join(names), default_target=_default_target(names))
        return text


def _add_demo(sub) -> None:
    p = sub.add_parser(
        "demo",
        formatter_class=_DemoHelp,
        help="dock in a procedural kitchen (no files needed)",
        description="Build the procedural kitchen scene, dock the robot at one of its targets, "
        f"print a summary and write {DEMO_SCENE_FILE} (the scene's points, for 'motojax solve'), "
        "result.json and docking.png.",
    )
    p.add_argument("--robot", choices=ROBOTS, default="stretch", help="built-in robot")
    p.add_argument("--out", default="motojax-demo", help="output folder (default: %(default)s)")
    p.add_argument("--seed", type=_seed, default=0, help="solver seed (default: 0)")
    p.add_argument(
        "--target",
        metavar="NAME",
        help="kitchen target, one of: {targets} (default: {default_target})",
    )
    _common(p)
    p.set_defaults(func=run_demo)


def _add_solve(sub) -> None:
    p = sub.add_parser(
        "solve",
        help="dock in a scene file",
        description="Dock the robot at TARGET in a scene file (.ply .pcd .xyz .npy .obj .stl "
        ".glb; metres, z up, floor at z = 0) and write the result as JSON.",
        epilog=f"{EXIT_CODES}.",
    )
    p.add_argument("scene", metavar="SCENE", help="scene file")
    p.add_argument("--target", required=True, metavar="X,Y,Z", help="target keypoint (m)")
    robot = p.add_mutually_exclusive_group()
    robot.add_argument("--robot", help=f"built-in robot: {', '.join(ROBOTS)} (default: stretch)")
    robot.add_argument("--mjcf", metavar="FILE", help="robot MJCF file (needs --keypoint-site)")
    p.add_argument(
        "--keypoint-site",
        action="append",
        metavar="NAME",
        help="MJCF site of the arm keypoint (repeat for several arms)",
    )
    p.add_argument("--arm", help="arm to use (name); default: try every arm, keep the best")
    p.add_argument("--start", metavar="Q1,Q2,...", help="start configuration (dof numbers)")
    p.add_argument("--voxel", type=float, default=0.02, help="distance-field voxel (m)")
    p.add_argument("--seed", type=_seed, default=0, help="solver seed (default: 0)")
    p.add_argument("--out", default="result.json", help="result JSON (default: %(default)s)")
    p.add_argument(
        "--plot",
        metavar="PNG",
        help="also write a figure: the driven path with its time from above, the arm along the "
        "path from the side",
    )
    p.add_argument("--glb", metavar="GLB", help="also write the scene and robot as GLB")
    _common(p)
    p.set_defaults(func=run_solve)


def _add_serve(sub) -> None:
    from motojax import serve  # imports Ray only when the command runs

    _common(serve.add_parser(sub))


def _add_bench(sub) -> None:
    p = sub.add_parser(
        "bench",
        help="run the benchmarks (python -m benchmarks.run)",
        description="Run the benchmark suite of a motojax source checkout; results go to "
        "benchmarks/results/.",
    )
    p.add_argument("--quick", action="store_true", help="small sizes, a few minutes")
    p.add_argument("--root", help="source checkout holding benchmarks/ (default: found)")
    _common(p)
    p.set_defaults(func=run_bench)


def parse_floats(option: str, text: str, count: int | None = None) -> list[float]:
    """``"1,2,3"`` -> [1.0, 2.0, 3.0]; UsageError naming ``option`` when malformed."""
    parts = [s.strip() for s in text.split(",")]
    try:
        values = [float(s) for s in parts]
    except ValueError:
        raise UsageError(f"{option}: expected comma-separated numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise UsageError(f"{option}: numbers must be finite, got {text!r}")
    if count is not None and len(values) != count:
        raise UsageError(f"{option}: expected {count} numbers, got {len(values)} in {text!r}")
    return values


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return value


def _join_negative_values(argv: list[str]) -> list[str]:
    """``--target -1,2,0.5`` -> ``--target=-1,2,0.5`` (argparse reads ``-1,...`` as a flag)."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] in _VALUE_OPTIONS and i + 1 < len(argv) and argv[i + 1].startswith("-"):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


# ---------------------------------------------------------------------- progress and output


def summary_table(
    robot, result, config, target_name: str | None = None, region: str | None = None
) -> str:
    """The docking result as an aligned two-column text table (angles in degrees, labelled);
    ``region``: the base-region row (default: from ``result.report``)."""
    r_min, r_max = config.margin_bounds(robot)
    stats = result.stats
    x, y, yaw = result.base
    note = stats.get("trajectory_note") or "every waypoint clear"
    terms = ", ".join(f"{k} {v:.3g}" for k, v in result.terms.items())
    target = ", ".join(f"{v:.3f}" for v in result.target)
    rows = [
        ("robot", f"{robot.name} (arm: {result.arm_name})"),
        ("target", f"{target_name + '  ' if target_name else ''}({target}) m"),
        ("feasible", "yes" if result.feasible else f"NO: {result.reason}"),
        ("base x, y, yaw", f"x {x:.3f} m, y {y:.3f} m, yaw {math.degrees(yaw):.1f} deg"),
        ("arm joints", joints_text(robot, robot.arm_joint_names, result.arm)),
        ("reach error", f"{result.reach_error * 100:.2f} cm (tol {config.reach_tol * 100:.1f} cm)"),
        ("clearance", f"{result.clearance * 100:.2f} cm (eps0 {config.eps0 * 100:.1f} cm)"),
        ("closest geom", str(stats.get("closest_geom", "?"))),
        ("margin radius", f"{result.radius:.3f} m (r_min..r_max {r_min:.2f}..{r_max:.2f} m)"),
        ("base region", region or _region_row(result)),
        ("alternatives", _alternatives_row(result)),
        ("trajectory", f"{len(result.trajectory)} waypoints, {note}"),
        ("cost", f"{result.cost:.4f} ({terms})"),
        ("solve time", f"{stats['seconds']:.2f} s, {stats['evaluations']:,} evaluations"),
        ("compile time", _compile_row(stats)),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def joints_text(robot, names, values) -> str:
    """``joint_lift 0.779 m  joint_wrist_yaw 78.8 deg``: slide joints in metres, hinge joints
    in degrees (the arrays stay in radians)."""
    model = robot.model
    parts = []
    for name, value in zip(names, values, strict=True):
        if int(model.jnt_type[model.joint(name).id]) == int(mujoco.mjtJoint.mjJNT_SLIDE):
            parts.append(f"{name} {value:.3f} m")
        else:
            parts.append(f"{name} {math.degrees(value):.1f} deg")
    return "  ".join(parts)


def _compile_row(stats: dict) -> str:
    """How the docking program was obtained: compiled now, loaded from the cache, or reused."""
    how = {"compiled": "compiled", "loaded": "loaded from the cache", "memory": "compiled before"}
    return f"{stats['compile_seconds']:.1f} s ({how[stats['program']]})"


def _region_row(result, applied: bool = True, why: str = "") -> str:
    """The base-region verdict; ``applied`` False: no region constrained the base."""
    row = result.report.get("base_region", {})
    if not applied:
        return f"none applied ({why})" if why else "none applied"
    if not row:
        return "not checked"
    return "inside" if row["ok"] else f"{row['value'] * 100:.1f} cm outside"


def region_line(scene, problem, result) -> str:
    """The base-region row for ``result`` of ``problem`` in ``scene``: whether a region applied
    (an explicit one, else the scanned floor when it is large enough) and, when none did, how
    far the base stands outside the scanned area."""
    applied = result.report.get("base_region", {}).get("applied")
    if applied is None:
        applied = solver.resolve_region(scene, problem.base_region) is not None
    if applied:
        return _region_row(result)
    if problem.base_region == "anywhere":
        why = "base_region='anywhere'"
    elif len(scene.floor_points) == 0:
        why = "the scan has no floor points"
    else:
        why = f"the scan has too little floor: {len(scene.floor_points):,} floor points"
    away = outside_scan(scene, result.base)
    where = f"; base {away:.2f} m outside the scanned area" if away > 0.05 else ""
    return f"none applied ({why}){where}"


def outside_scan(scene, base) -> float:
    """Horizontal distance (m) from ``base`` (x, y, ...) to the xy bounding box of the scene's
    points and floor points (0 inside)."""
    xy = np.concatenate([scene.points[:, :2], scene.floor_points[:, :2]], axis=0)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    gap = np.maximum(np.maximum(lo - base[:2], base[:2] - hi), 0.0)
    return float(np.hypot(*gap))


def _alternatives_row(result) -> str:
    """Other feasible docking poses (x, y, yaw), for a navigation stack that cannot reach the
    best one."""
    if not result.alternatives:
        return "none found"
    poses = [
        f"({a.base[0]:.2f}, {a.base[1]:.2f}, {math.degrees(a.base[2]):.0f} deg)"
        for a in result.alternatives
    ]
    return "  ".join(poses)


def _write_json(result, path: Path, extra: dict[str, Any]) -> None:
    """``result.to_dict()`` plus ``extra`` keys, as indented JSON."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**result.to_dict(), **extra}, indent=2) + "\n")


def _say(text: str) -> None:
    print(text, flush=True)


# ---------------------------------------------------------------------- library access


def _viz():
    """``motojax.viz``, imported when first drawn with (matplotlib costs ~0.3 s at start)."""
    from motojax import viz

    return viz


def _solve(robot, scene, problem, config, seed: int, verbose: bool = True):
    """mj.solve with a progress line; the compile note shows in a process that has no program."""
    fresh = solver.compile_count(robot) == 0
    with progress(COMPILE_NOTE if fresh else "solving", verbose):
        return mj.solve(robot, scene, problem, config=config, seed=seed)


def _verbose(args: argparse.Namespace) -> bool:
    return not getattr(args, "quiet", False)


# ---------------------------------------------------------------------- commands


def run_demo(args: argparse.Namespace) -> int:
    """``motojax demo``: the procedural kitchen, one target, a summary, the scene, result.json
    and a plot, then the ``motojax solve`` command that solves it again from the scene file."""
    verbose = _verbose(args)
    with progress(f"loading {args.robot}", verbose):
        robot = _cache.cached_robot(args.robot)
    folder = Path(args.out)
    result, _ = demo(robot, folder, seed=args.seed, target=args.target, show=_say, verbose=verbose)
    files = ", ".join(str(folder / f) for f in (DEMO_SCENE_FILE, "result.json", "docking.png"))
    _say(f"wrote {files}")
    command = solve_command(folder, robot, result, args.seed)
    _say(f"solve it again from the scene file:\n  {command}")
    return 0


def solve_command(folder: Path, robot: mj.Robot, result: mj.DockingResult, seed: int) -> str:
    """The ``motojax solve`` command line that re-solves the demo from its scene file."""
    target = ",".join(np.format_float_positional(float(v), precision=6) for v in result.target)
    out = folder / "solve.json"
    scene = folder / DEMO_SCENE_FILE
    return f"motojax solve {scene} --target={target} --robot {robot.name} --seed {seed} --out {out}"


def demo(
    robot: mj.Robot,
    out: str | os.PathLike,
    seed: int = 0,
    target: str | None = None,
    show=None,
    verbose: bool = True,
) -> tuple[mj.DockingResult, str]:
    """Dock ``robot`` at a target of the procedural kitchen (seed 0); write ``scene.npy`` (its
    (N, 3) points), ``result.json`` and ``docking.png`` to the folder ``out``. Returns the result
    and its summary table, which ``show(table)`` (if given) receives first, before the files
    are written."""
    with progress(f"building the procedural {DEMO_SCENE} scene", verbose):
        ps = mj.scenes.generate(DEMO_SCENE, 0)
        scene = mj.Scene.from_points(ps.points, voxel_size=0.02)
    name = demo_target(ps, target)
    config = mj.SolverConfig()
    problem = mj.DockingProblem(target=ps.targets[ps.target_names.index(name)])
    result = _solve(robot, scene, problem, config, seed, verbose)
    region = region_line(scene, problem, result)
    table = summary_table(robot, result, config, target_name=name, region=region)
    if show is not None:
        show(table)
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    np.save(folder / DEMO_SCENE_FILE, np.asarray(ps.points, dtype=np.float32))
    extra = {"robot": robot.name, "joint_names": list(robot.joint_names), "scene": DEMO_SCENE}
    _write_json(result, folder / "result.json", {**extra, "target_name": name})
    _viz().plot_docking(robot, ps, result, path=folder / "docking.png", config=config)
    return result, table


def _default_target(names: list[str]) -> str:
    return next((n for n in DEMO_TARGETS if n in names), names[0])


def demo_target(ps, name: str | None = None) -> str:
    """The demo target: ``name`` if given (checked), else the first of DEMO_TARGETS present."""
    if name is not None:
        if name not in ps.target_names:
            raise UsageError(f"--target: {name!r} is not a {ps.name} target; {ps.target_names}")
        return name
    return _default_target(ps.target_names)


def run_solve(args: argparse.Namespace) -> int:
    """``motojax solve SCENE --target X,Y,Z``: dock in a scene file, write JSON (and plots).
    Returns 0 when the answer is feasible, 1 when it is not."""
    target = parse_floats("--target", args.target, 3)
    start_values = None if args.start is None else parse_floats("--start", args.start)
    _check_inputs(args)
    verbose = _verbose(args)
    robot = _robot(args, verbose)
    start = None if start_values is None else solver.check_start(robot, start_values)
    robot.arm_index(args.arm)  # a bad arm name fails here, before the scene is built
    problem = mj.DockingProblem(target=target, start=start, arm=args.arm)
    with progress(f"loading {args.scene}", verbose):
        scene = mj.Scene.from_file(args.scene, voxel_size=args.voxel)
    config = mj.SolverConfig()
    result = _solve(robot, scene, problem, config, args.seed, verbose)
    _say(summary_table(robot, result, config, region=region_line(scene, problem, result)))
    extra = {"robot": robot.name, "joint_names": list(robot.joint_names), "scene": args.scene}
    _write_json(result, Path(args.out), extra)
    if args.plot:
        _viz().plot_docking(robot, scene, result, path=args.plot, config=config)
    if args.glb:
        _viz().export_glb(robot, scene, result.q, args.glb, target=result.target)
    _say(f"wrote {', '.join(p for p in (args.out, args.plot, args.glb) if p)}")
    if not result.feasible:
        sys.stderr.write(f"motojax: infeasible: {result.reason} (exit status 1)\n")
        return 1
    return 0


def _check_inputs(args: argparse.Namespace) -> None:
    """Cheap checks before the robot and the scene are loaded (seconds each)."""
    for option, path in (("SCENE", args.scene), ("--mjcf", args.mjcf)):
        if path is not None and not os.path.isfile(path):
            raise UsageError(f"{option}: no such file {path!r}")
    if args.robot is not None and args.robot not in ROBOTS:
        raise UsageError(f"--robot: unknown robot {args.robot!r}; built-in robots: {list(ROBOTS)}")
    if args.mjcf is not None and not args.keypoint_site:
        raise UsageError("--mjcf needs --keypoint-site NAME (the arm keypoint site)")
    if args.mjcf is None and args.keypoint_site:
        raise UsageError("--keypoint-site is only used with --mjcf")
    if not args.voxel > 0:
        raise UsageError(f"--voxel must be > 0, got {args.voxel}")


def _robot(args: argparse.Namespace, verbose: bool = True):
    with progress("loading the robot", verbose):
        if args.mjcf is not None:
            return mj.Robot.from_mjcf(args.mjcf, keypoint_sites=args.keypoint_site)
        return _cache.cached_robot(args.robot or "stretch")


def run_bench(args: argparse.Namespace) -> int:
    """``motojax bench``: ``python -m benchmarks.run [--quick]`` from the source checkout."""
    root = find_benchmarks(args.root)
    cmd = [sys.executable, "-m", "benchmarks.run", *(["--quick"] if args.quick else [])]
    print(f"running {' '.join(cmd[1:])} in {root}", file=sys.stderr, flush=True)
    return subprocess.call(cmd, cwd=root)


def find_benchmarks(root: str | None = None) -> Path:
    """The folder holding ``benchmarks/run.py``: ``root`` if given, else the checkout motojax
    is installed from (editable install), else the current folder; UsageError when none."""
    if root is not None:
        candidates = [Path(root)]
    else:
        spec = importlib.util.find_spec("motojax")
        here = [Path(spec.origin).resolve().parent.parent] if spec and spec.origin else []
        candidates = [*here, Path.cwd()]
    for folder in candidates:
        if (folder / "benchmarks" / "run.py").is_file():
            return folder
    looked = ", ".join(str(c) for c in candidates)
    raise UsageError(
        f"benchmarks not found (no benchmarks/run.py in {looked}); run 'motojax bench' from a "
        "motojax source checkout or pass --root"
    )


# ---------------------------------------------------------------------- entry point


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 ok, 1 infeasible or a failure, 2 bad
    arguments or input)."""
    parser = build_parser()
    args = parser.parse_args(_join_negative_values(list(sys.argv[1:] if argv is None else argv)))
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="motojax: %(message)s",
    )
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return args.func(args)
    except (ValueError, NotImplementedError, OSError) as err:  # UsageError is a ValueError
        if args.debug:
            raise
        sys.stderr.write(f"motojax: error: {_one_line(err)}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("motojax: interrupted\n")
        return 130
    except Exception as err:
        if args.debug:
            raise
        sys.stderr.write(
            f"motojax: error: {type(err).__name__}: {_one_line(err)} (rerun with --debug for the "
            "traceback)\n"
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
