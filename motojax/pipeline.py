"""From RGB-D frames to a docking pose: MoTo's whole loop (Section 4) in one call.

    frames = mj.pipeline.load_frames("views/")            # or [mj.keypoints.Frame(...), ...]
    result = mj.dock_from_views(robot, frames, selector, "open the drawer")
    result.stats["keypoint_selection"]                    # TK, votes, what each view chose

The chain: fuse the frames into one scene cloud, propose keypoints per frame (the frame's own
features and masks, else colour + surface normal features and depth-discontinuity segments),
draw numbered marks, ask the selector once per frame in frame order, vote in 3-D (Eq. 5),
choose the arm when the robot has several, solve (Eq. 6), trajectory (Algorithm 1).

A selector is any ``motojax.keypoints.Selector`` (a VLM wrapper, a script, a rule): it receives
the marked image (H, W, 3) uint8, the instruction, the candidates' pixels (n, 2) (u, v) and how
many to return, and returns candidate indices, most relevant first. A 3-D point (x, y, z) in
place of a selector picks, in every frame, the candidates nearest it.

The ``motojax dock-views DIR`` command reads a folder of frames (``load_frames``) and writes
result.json, the marked images and the docking plot.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import math
import re
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from motojax import keypoints as kp
from motojax._validate import count as _count
from motojax._validate import positive as _positive
from motojax.keypoints import _checks
from motojax.problem import DockingProblem, DockingResult, SolverConfig
from motojax.robot import Robot
from motojax.scene import Scene
from motojax.solver import solve

__all__ = [
    "ViewSelection",
    "ViewsTarget",
    "add_parser",
    "dock_from_views",
    "dock_target",
    "load_frames",
    "run",
    "target_from_views",
]

log = logging.getLogger("motojax")

CAMERAS = "cameras.json"
_COLOR = re.compile(r"^color_(.+)\.png$")
_DEPTH = re.compile(r"^depth_(.+)\.(png|npy)$")
_DEPTH_HINT = 'set "depth_scale" in cameras.json: metres = raw / depth_scale, 1000 for millimetres'


class ViewSelection(NamedTuple):
    """What one frame proposed and its selector chose.

    view: frame index; marked: (H, W, 3) uint8, the image the selector saw; candidates: (n, 2)
    (u, v) pixels of the marks; candidate_points: (n, 3) their world points; selected: indices
    into ``candidates``, most relevant first; points: (s, 3) the selected candidates' points.
    """

    view: int
    marked: np.ndarray
    candidates: np.ndarray
    candidate_points: np.ndarray
    selected: list[int]
    points: np.ndarray


class ViewsTarget(NamedTuple):
    """The target keypoint (TK) voted from frames, and the scene fused from them.

    point: (3,) TK; count: selected candidates within ``tau`` of it (Eq. 5); tau: the vote's
    radius (m); selections: one ViewSelection per frame; keypoint: the full
    ``keypoints.TargetKeypoint``; scene: the fused ``Scene``.
    """

    point: np.ndarray
    count: int
    tau: float
    selections: list[ViewSelection]
    keypoint: kp.TargetKeypoint
    scene: Scene

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the TK, the vote count, tau and each view's candidates and choices."""
        agreement = self.keypoint.per_view_agreement
        views = []
        for s in self.selections:
            row = agreement[s.view] if s.selected else math.nan
            views.append(
                {
                    "view": s.view,
                    "candidates": s.candidates.tolist(),
                    "selected": list(s.selected),
                    "selected_pixels": s.candidates[s.selected].tolist(),
                    "selected_points": s.points.tolist(),
                    "agreement": None if math.isnan(row) else float(row),
                }
            )
        return {
            "target": self.point.tolist(),
            "votes": int(self.count),
            "tau": self.tau,
            "views": views,
        }


# --------------------------------------------------------------------------------------------
# Frames -> target keypoint


def target_from_views(
    frames: Sequence[kp.Frame],
    selector: kp.Selector | Sequence[float],
    instruction: str = "",
    *,
    tau: float = 0.03,
    per_view: int = 1,
    k: int = 5,
    merge_dist: float = 0.03,
    voxel_size: float = 0.02,
    depth_trunc: float | None = None,
    seed: int = 0,
) -> ViewsTarget:
    """The keypoint half of the loop: fuse, propose, mark, select (``per_view`` per frame, in
    frame order), vote (Eq. 5).

    selector: a ``keypoints.Selector`` or a (3,) world point whose nearest candidates are
    picked. ``k`` and ``merge_dist`` go to ``keypoints.propose``; 3 cm (ReKep: 6 cm) keeps a
    mark within the vote radius of a small part. A frame without candidates is not asked.
    Raises ValueError naming the frame for a bad selector answer, and when none selected.
    """
    frames = _check_frames(frames)
    tau = _positive("tau", tau)
    per_view = _count("per_view", per_view)
    clouds, selections = [], []
    for i, frame in enumerate(frames):
        points = frame.points(depth_trunc)
        clouds.append(points[np.all(np.isfinite(points), axis=-1)])
        proposals = kp.propose_frame(frame, k, merge_dist, seed, depth_trunc)
        selections.append(_select(i, frame, proposals, selector, instruction, per_view))
    cloud = np.concatenate(clouds, axis=0)
    if cloud.shape[0] == 0:
        raise ValueError("frames have no valid depth pixel: the fused scene cloud is empty")
    views = [
        kp.View(f.rgb, f.depth, f.K, f.T_world_cam, s.candidates[s.selected])
        for f, s in zip(frames, selections, strict=True)
        if s.selected
    ]
    if not views:
        raise ValueError("no frame selected a candidate: nothing to vote with")
    tk = kp.target_keypoint(views, tau, depth_trunc=depth_trunc, scene_points=cloud)
    scene = Scene.from_points(cloud, voxel_size=voxel_size)
    return ViewsTarget(tk.point.astype(np.float64), int(tk.count), tau, selections, tk, scene)


def _check_frames(frames: Sequence[kp.Frame]) -> list[kp.Frame]:
    frames = list(frames) if isinstance(frames, Sequence) else []
    if not frames:
        raise ValueError("frames must be a non-empty sequence of keypoints.Frame, got none")
    for i, frame in enumerate(frames):
        if not isinstance(frame, kp.Frame):
            raise ValueError(f"frames[{i}] must be a keypoints.Frame, got {type(frame).__name__}")
    return frames


def _select(
    view: int,
    frame: kp.Frame,
    proposals: kp.Proposals,
    selector: kp.Selector | Sequence[float],
    instruction: str,
    n: int,
) -> ViewSelection:
    """Mark the proposals on the frame's image and ask the selector for up to n of them."""
    pixels, points = proposals.pixels, proposals.points
    marked = kp.draw_marks(frame.rgb, pixels) if len(pixels) else frame.rgb.copy()
    chosen: list[int] = []
    if len(pixels):
        if not isinstance(selector, kp.Selector):
            selector = kp.NearestToHintSelector(_hint(selector), points)
        chosen = _check_choice(view, selector.select(marked, instruction, pixels, n), len(pixels))
    else:
        log.warning("frame %d has no keypoint candidates; its selector is not asked", view)
    return ViewSelection(view, marked, pixels, points, chosen, points[chosen].reshape(-1, 3))


def _hint(selector: object) -> np.ndarray:
    try:
        return _checks._array("hint", selector, 1, (3,))
    except ValueError:
        raise ValueError(
            f"selector must be a keypoints.Selector or a 3-D point (x, y, z), got {selector!r}"
        ) from None


def _check_choice(view: int, chosen: object, n_candidates: int) -> list[int]:
    try:
        indices = [int(i) for i in chosen]  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ValueError(
            f"selector must return candidate indices for frame {view}, got {chosen!r}"
        ) from None
    bad = [i for i in indices if not 0 <= i < n_candidates]
    if bad:
        raise ValueError(
            f"selector returned {bad} for frame {view}, which has {n_candidates} candidates"
        )
    return indices


# --------------------------------------------------------------------------------------------
# Target keypoint -> docking


def dock_from_views(
    robot: Robot,
    frames: Sequence[kp.Frame],
    selector: kp.Selector | Sequence[float],
    instruction: str = "",
    config: SolverConfig | None = None,
    seed: int = 0,
    *,
    start: Any = None,
    gripper_contents: Mapping[str, str] | None = None,
    arm_selector: kp.ArmSelector | None = None,
    **target_kwargs: Any,
) -> DockingResult:
    """RGB-D frames -> TK -> docking pose and trajectory, MoTo's loop in one call.

    frames: ``keypoints.Frame`` views; selector: a ``keypoints.Selector`` or a (3,) world hint.
    ``target_kwargs`` go to ``target_from_views`` (tau, per_view, k, merge_dist, voxel_size,
    depth_trunc). The arm (robots with several) is ``keypoints.choose_arm``'s, from each arm
    keypoint's distance to TK at ``start`` (None: the robot's home), ``gripper_contents``
    (default: all empty) and ``arm_selector``. Returns the DockingResult with
    ``stats["keypoint_selection"]``: ``ViewsTarget.to_dict()`` plus the arm choice.
    """
    views = target_from_views(frames, selector, instruction, seed=seed, **target_kwargs)
    return dock_target(
        robot, views, instruction, config, seed, start, gripper_contents, arm_selector
    )


def dock_target(
    robot: Robot,
    views: ViewsTarget,
    instruction: str = "",
    config: SolverConfig | None = None,
    seed: int = 0,
    start: Any = None,
    gripper_contents: Mapping[str, str] | None = None,
    arm_selector: kp.ArmSelector | None = None,
) -> DockingResult:
    """The docking half: choose the arm, solve at ``views.point`` in ``views.scene``, attach
    the keypoint selection to ``result.stats["keypoint_selection"]``."""
    arm, distances = _choose_arm(
        robot, views.point, instruction, start, gripper_contents, arm_selector
    )
    problem = DockingProblem(target=views.point, start=start, arm=arm)
    result = solve(robot, views.scene, problem, config=config, seed=seed)
    selection = views.to_dict()
    selection["arm"] = {"name": result.arm_name, "keypoint_distances": distances}
    result.stats["keypoint_selection"] = selection
    return result


def _choose_arm(
    robot: Robot,
    tk: np.ndarray,
    instruction: str,
    start: Any,
    gripper_contents: Mapping[str, str] | None,
    arm_selector: kp.ArmSelector | None,
) -> tuple[str | None, dict[str, float]]:
    """(arm name or None for a one-arm robot, arm -> keypoint distance to TK at the start)."""
    if robot.num_arms == 1:
        return None, {}
    q = robot.home() if start is None else np.asarray(start, dtype=np.float32)
    keypoints = np.asarray(robot.keypoints(q))
    distances = {
        name: float(np.linalg.norm(keypoints[i] - tk)) for i, name in enumerate(robot.arm_names)
    }
    contents = gripper_contents or {name: "empty" for name in robot.arm_names}
    return kp.choose_arm(instruction, distances, contents, arm_selector), distances


# --------------------------------------------------------------------------------------------
# The folder layout


def load_frames(folder: str | Path) -> tuple[list[str], list[kp.Frame]]:
    """Frames from ``folder``: ``color_<name>.png``, ``depth_<name>.png`` or ``.npy`` and one
    ``cameras.json``; returns (names, frames), names in natural order.

    cameras.json: ``{"depth_scale": 1000, "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
    "views": {"<name>": {"K": ..., "T_world_cam": 4x4 camera-to-world, OpenCV frame}}}``;
    depth in metres = raw / depth_scale (default 1); a view's own K replaces the shared one.
    Raises ValueError with the file or field and the offending value.
    """
    root = Path(folder)
    if not root.is_dir():
        raise ValueError(f"{folder}: not a folder")
    colours, depths = _frame_files(root)
    cameras = _read_cameras(root)
    scale = _positive(f"{CAMERAS} depth_scale", cameras.get("depth_scale", 1.0))
    views = cameras.get("views")
    if not isinstance(views, Mapping):
        raise ValueError(f'{CAMERAS}: "views" must map view names to cameras, got {views!r}')
    frames = [
        _load_frame(root, name, colours[name], depths[name], views, cameras.get("K"), scale)
        for name in colours
    ]
    return list(colours), frames


def _natural(name: str) -> tuple:
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name))


def _frame_files(root: Path) -> tuple[dict[str, Path], dict[str, Path]]:
    """{name: colour file} in natural order and {name: depth file}; each colour needs a depth."""
    colours, depths = {}, {}
    for path in root.iterdir():
        if m := _COLOR.match(path.name):
            colours[m.group(1)] = path
        elif m := _DEPTH.match(path.name):
            if m.group(1) in depths:
                raise ValueError(f"{root}: two depth images for view {m.group(1)!r}: pick one")
            depths[m.group(1)] = path
    if not colours:
        raise ValueError(f"{root}: no color_*.png image")
    for name, path in colours.items():
        if name not in depths:
            raise ValueError(f"{path}: no depth image (depth_{name}.png or depth_{name}.npy)")
    for name, path in depths.items():
        if name not in colours:
            raise ValueError(f"{path}: no colour image color_{name}.png")
    return {n: colours[n] for n in sorted(colours, key=_natural)}, depths


def _read_cameras(root: Path) -> dict[str, Any]:
    path = root / CAMERAS
    try:
        cameras = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: missing (intrinsics and camera-to-world per view)") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(cameras, dict):
        raise ValueError(f"{path}: must hold a JSON object, got {type(cameras).__name__}")
    return cameras


def _load_frame(
    root: Path,
    name: str,
    colour: Path,
    depth: Path,
    views: Mapping[str, Any],
    shared_K: Any,
    scale: float,
) -> kp.Frame:
    camera = views.get(name)
    if not isinstance(camera, Mapping):
        raise ValueError(f"{CAMERAS}: views has no camera {name!r} for {colour.name}")
    where = f"{CAMERAS} views[{name!r}]"
    K = camera.get("K", shared_K)
    if K is None:
        raise ValueError(f'{where}: no "K" (and no shared "K")')
    if "T_world_cam" not in camera:
        raise ValueError(f'{where}: no "T_world_cam"')
    rgb = _read_colour(colour)
    z = _read_depth(depth) / scale
    if z.shape != rgb.shape[:2]:
        raise ValueError(f"{depth.name} is {z.shape} pixels but {colour.name} is {rgb.shape[:2]}")
    kp.check_depth_units(f"{depth.name} / depth_scale {scale:g}", z, _DEPTH_HINT)
    return kp.Frame(
        rgb,
        z,
        _checks._intrinsics(f"{where}.K", K),
        _checks._pose(f"{where}.T_world_cam", camera["T_world_cam"]),
    )


def _read_colour(path: Path) -> np.ndarray:
    from PIL import Image

    try:
        with Image.open(path) as image:
            return np.asarray(image.convert("RGB"), dtype=np.uint8)
    except OSError as err:
        raise ValueError(f"{path}: not a readable PNG ({err})") from None


def _read_depth(path: Path) -> np.ndarray:
    from PIL import Image

    try:
        if path.suffix == ".npy":
            raw = np.load(path, allow_pickle=False)
        else:
            with Image.open(path) as image:
                raw = np.asarray(image)
    except (OSError, ValueError) as err:
        raise ValueError(f"{path}: not a readable depth image ({err})") from None
    if raw.ndim != 2 or not (np.issubdtype(raw.dtype, np.number)):
        raise ValueError(
            f"{path}: depth must be one channel of numbers, got {raw.dtype} {raw.shape}"
        )
    return raw.astype(np.float64)


# --------------------------------------------------------------------------------------------
# The dock-views command


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``dock-views`` on ``subparsers`` (``ArgumentParser.add_subparsers()``)."""
    p = subparsers.add_parser(
        "dock-views",
        help="dock from a folder of RGB-D frames",
        description="Fuse the RGB-D frames of DIR (color_*.png, depth_*.png or .npy, "
        "cameras.json), propose and mark keypoints, select one per frame, vote the target "
        "keypoint (MoTo Eq. 5) and dock at it; writes result.json, marked_*.png and "
        "docking.png. Selection: --pick X,Y,Z (the candidates nearest a world point), "
        "--selector MODULE:NAME (a Selector, e.g. a VLM wrapper, built with no arguments), "
        "else the candidates nearest each image's centre.",
        epilog="exit status: 0 feasible, 1 solved but infeasible (reason printed), 2 bad input.",
    )
    p.add_argument("folder", metavar="DIR", help="folder of frames")
    p.add_argument("--robot", default="stretch", help="built-in robot (default: %(default)s)")
    p.add_argument("--hint", default="", metavar="TEXT", help="instruction for the selector")
    choose = p.add_mutually_exclusive_group()
    choose.add_argument("--pick", metavar="X,Y,Z", help="select the candidates nearest this point")
    choose.add_argument("--selector", metavar="MODULE:NAME", help="a Selector class or factory")
    p.add_argument("--tau", type=float, default=0.03, help="vote radius (m, default: 0.03)")
    p.add_argument("--per-view", type=int, default=1, help="candidates selected per frame")
    p.add_argument("--voxel", type=float, default=0.02, help="distance-field voxel (m)")
    p.add_argument("--config", metavar="JSON", help="SolverConfig fields as a JSON file")
    p.add_argument("--seed", type=int, default=0, help="seed (default: 0)")
    p.add_argument("--out", default="motojax-views", help="output folder (default: %(default)s)")
    for flag, extra in (("--debug", {}), ("-v", {"dest": "verbose"}), ("-q", {"dest": "quiet"})):
        p.add_argument(flag, action="store_true", default=argparse.SUPPRESS, **extra)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """``motojax dock-views DIR``: 0 when the docking is feasible, 1 when it is not."""
    from motojax import _cache, viz
    from motojax._progress import progress

    verbose = not getattr(args, "quiet", False)
    selector = _cli_selector(args)
    config = _cli_config(args.config)
    with progress(f"reading {args.folder}", verbose):
        names, frames = load_frames(args.folder)
    with progress(f"loading {args.robot}", verbose):
        robot = _cache.cached_robot(args.robot)
    with progress(f"keypoints from {len(frames)} views", verbose):
        views = target_from_views(
            frames,
            selector,
            args.hint,
            tau=args.tau,
            per_view=args.per_view,
            voxel_size=args.voxel,
            seed=args.seed,
        )
    with progress("solving (a first run compiles the solver)", verbose):
        result = dock_target(robot, views, args.hint, config, args.seed)
    out = Path(args.out)
    _write(out, robot, names, views, result, config or SolverConfig(), args.folder, viz)
    print(result.summary(), flush=True)
    print(f"wrote {out / 'result.json'}, {out / 'docking.png'}, {len(names)} marked images")
    if not result.feasible:
        sys.stderr.write(f"motojax: infeasible: {result.reason} (exit status 1)\n")
        return 1
    return 0


def _write(out, robot, names, views, result, config, folder, viz) -> None:
    from PIL import Image

    out.mkdir(parents=True, exist_ok=True)
    extra = {"robot": robot.name, "joint_names": list(robot.joint_names), "views": str(folder)}
    (out / "result.json").write_text(json.dumps({**result.to_dict(), **extra}, indent=2) + "\n")
    for name, s in zip(names, views.selections, strict=True):
        Image.fromarray(s.marked).save(out / f"marked_{name}.png")
    fig = viz.plot_topdown(robot, views.scene, result, path=out / "docking.png", config=config)
    import matplotlib.pyplot as plt

    plt.close(fig)


def _cli_selector(args: argparse.Namespace) -> kp.Selector | list[float]:
    if args.pick is not None:
        try:
            values = [float(s) for s in args.pick.split(",")]
        except ValueError:
            values = []
        if len(values) != 3 or not all(math.isfinite(v) for v in values):
            raise ValueError(f"--pick: expected X,Y,Z (3 finite numbers), got {args.pick!r}")
        return values
    if args.selector is None:
        return kp.NearestToPixelSelector()
    module, _, attr = args.selector.partition(":")
    try:
        made = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError, ValueError) as err:
        raise ValueError(f"--selector: cannot import {args.selector!r} ({err})") from None
    selector = made if isinstance(made, kp.Selector) else made()
    if not isinstance(selector, kp.Selector):
        raise ValueError(f"--selector: {args.selector!r} has no select(image, instruction, ...)")
    return selector


def _cli_config(path: str | None) -> SolverConfig | None:
    if path is None:
        return None
    try:
        fields = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"--config: cannot read {path!r} ({err})") from None
    if not isinstance(fields, dict):
        raise ValueError(f"--config: {path} must hold a JSON object of SolverConfig fields")
    try:
        return SolverConfig(**fields)
    except TypeError as err:
        raise ValueError(f"--config: {path}: {err}") from None
