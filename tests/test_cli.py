"""The ``motojax`` command line: the demo in-process (its program stored in the test cache), two
``solve`` subprocesses on the scene file it writes (they load that program: a feasible re-solve
exits 0, an unreachable target 1), the report rows, and argument errors, which end before
anything compiles (exit 2)."""

import json
import os
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path
from types import SimpleNamespace

import jax
import matplotlib.image
import numpy as np
import pytest
import trimesh

import motojax as mj
from motojax import _cache, cli, viz

REPO = Path(__file__).resolve().parents[1]


def _env(**extra) -> dict:
    env = dict(os.environ, **extra)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    return env


def run_cli(*args, timeout=60, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "motojax.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=_env(),
        cwd=cwd,
    )


def error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("motojax: error:")]


@pytest.fixture(scope="module")
def room_ply(tmp_path_factory):
    """A procedural table room written as a PLY point cloud, and its first target."""
    ps = mj.scenes.generate("table_room", 0)
    path = tmp_path_factory.mktemp("cli") / "room.ply"
    trimesh.PointCloud(ps.points).export(path)
    return path, ps.targets[0]


# ---------------------------------------------------------------------- demo, then solve its scene


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """The demo in-process, its program compiled afresh for a robot of its own and stored in the
    test cache, where the subprocesses below load it untraced. The test process stores no
    programs otherwise (conftest), and the session robot's copy of this one, compiled by
    earlier tests, is in memory only; JAX's persistent cache is off for this compile, since a
    program JAX read from there is not stored (``_cache.compile_programs``)."""
    folder = tmp_path_factory.mktemp("demo")
    robot = mj.load_robot("stretch")
    saved = _cache.SAVE_PROGRAMS, jax.config.jax_enable_compilation_cache
    _cache.SAVE_PROGRAMS = True
    jax.config.update("jax_enable_compilation_cache", False)
    try:
        result, table = cli.demo(robot, folder, seed=0, verbose=False)
    finally:
        _cache.SAVE_PROGRAMS = saved[0]
        jax.config.update("jax_enable_compilation_cache", saved[1])
    assert result.stats["program"] == "compiled"
    return folder, result, table


def test_demo_in_process(stretch, demo_run):
    folder, result, table = demo_run
    data = json.loads((folder / "result.json").read_text())
    assert data["target_name"] == cli.DEMO_TARGETS[0]
    assert data["robot"] == "stretch" and len(data["q"]) == stretch.dof
    assert (folder / "docking.png").stat().st_size > 10_000
    scene = np.load(folder / cli.DEMO_SCENE_FILE)
    np.testing.assert_array_equal(scene, mj.scenes.generate(cli.DEMO_SCENE, 0).points)
    assert result.feasible, result.reason
    assert "feasible" in table and "yes" in table
    assert f"yaw {np.degrees(result.base[2]):.1f} deg" in table
    assert "joint_lift" in table and " m  " in table


def test_solve_reads_the_demo_scene(demo_run, tmp_path, stretch):
    """The command the demo prints re-solves it from scene.npy (exit 0), with a start, a plot
    and a GLB added."""
    folder, demo_result, _ = demo_run
    command = shlex.split(cli.solve_command(folder, stretch, demo_result, 0))
    assert command[:2] == ["motojax", "solve"]
    start = stretch.home()
    out, png, glb = tmp_path / "r.json", tmp_path / "r.png", tmp_path / "r.glb"
    proc = run_cli(
        *command[1:], "--out", out, "--start", ",".join(map(str, start)), "--plot", png,
        "--glb", glb, timeout=900,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert cli.COMPILE_NOTE in proc.stderr  # progress is on by default
    for key in ("base x, y, yaw", "reach error", "clearance", "margin radius", "feasible"):
        assert key in proc.stdout
    assert " deg" in proc.stdout and "base region     none applied (" in proc.stdout
    data = json.loads(out.read_text())
    required = ("base", "arm", "q", "feasible", "reason", "reach_error", "clearance", "radius")
    for key in (*required, "terms", "trajectory", "stats"):
        assert key in data, key
    assert data["feasible"] is True and data["reason"] == ""
    assert len(data["q"]) == stretch.dof and len(data["base"]) == 3
    assert data["q"] == data["base"] + data["arm"]
    np.testing.assert_allclose(data["q"], demo_result.q, atol=0.02)  # about the demo's answer
    traj = np.asarray(data["trajectory"])
    assert traj.shape == (mj.SolverConfig().trajectory_steps + 1, stretch.dof)
    np.testing.assert_allclose(traj[0], start, atol=1e-5)
    assert set(data["terms"]) >= {"keypoint", "collision", "smoothness", "margin"}
    _assert_two_views(png, stretch, np.load(folder / cli.DEMO_SCENE_FILE), demo_result)
    reloaded = trimesh.load(glb)
    assert any(name.startswith("robot_") for name in reloaded.geometry)


def _assert_two_views(png, robot, scene, result):
    """The --plot PNG is the top-down and side views side by side: the size of
    ``viz.plot_docking``'s figure (not the top-down view's), something drawn in each half."""
    image = matplotlib.image.imread(png)
    fig = viz.plot_docking(robot, scene, result)
    width, height = fig.get_size_inches() * fig.dpi
    assert image.shape[:2] == (round(height), round(width))
    assert len([ax for ax in fig.axes if ax.get_label() != "<colorbar>"]) == 2
    drawn = image[..., :3].min(axis=-1) < 0.9
    half = image.shape[1] // 2
    assert drawn[:, :half].mean() > 0.02 and drawn[:, half:].mean() > 0.02


@pytest.mark.slow  # a CLI solve with its own program: ~38 s
def test_unreachable_target_exits_1(demo_run, tmp_path):
    folder, _, _ = demo_run
    out = tmp_path / "r.json"
    scene = folder / cli.DEMO_SCENE_FILE
    proc = run_cli("-q", "solve", scene, "--target", "0.9,1.16,3.0", "--out", out, timeout=900)
    assert proc.returncode == 1, proc.stderr
    assert "feasible        NO: " in proc.stdout
    assert "motojax: infeasible: " in proc.stderr
    assert "solving" not in proc.stderr  # --quiet
    data = json.loads(out.read_text())
    assert data["feasible"] is False and data["reason"]


def test_tests_use_a_temporary_cache(demo_run):
    root = _cache.cache_root()
    assert root is not None and root == Path(os.environ["MOTOJAX_CACHE_DIR"])
    assert not root.resolve().is_relative_to(_cache.default_cache_dir().resolve())
    if not os.environ.get("MOTOJAX_TEST_CACHE_DIR"):
        assert root.resolve().is_relative_to(Path(tempfile.gettempdir()).resolve())
    assert Path(jax.config.jax_compilation_cache_dir).resolve().is_relative_to(root.resolve())
    # the demo's program was stored there
    assert any((root / "programs").glob("docking-*.bin"))


def test_demo_runs_without_open3d(demo_run, tmp_path):
    """``motojax demo`` in a fresh process where ``import open3d`` fails (open3d is the
    optional ``io`` extra); it loads the program demo_run stored in the test cache."""
    code = (
        "import sys; sys.modules['open3d'] = None; from motojax import cli; "
        f"sys.exit(cli.main(['demo', '--out', {str(tmp_path)!r}]))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=900, env=_env()
    )
    assert proc.returncode == 0, proc.stderr
    assert cli.COMPILE_NOTE in proc.stderr
    for name in ("result.json", "docking.png", cli.DEMO_SCENE_FILE):
        assert (tmp_path / name).is_file(), name
    assert f"motojax solve {tmp_path / cli.DEMO_SCENE_FILE} --target=" in proc.stdout


# ---------------------------------------------------------------------- help and report rows


def test_demo_help_lists_the_targets():
    proc = run_cli("demo", "--help")
    assert proc.returncode == 0
    text = " ".join(proc.stdout.split())
    for name in mj.scenes.generate(cli.DEMO_SCENE, 0).target_names:
        assert name in text
    assert f"(default: {cli.DEMO_TARGETS[0]})" in text


def test_solve_help_documents_the_exit_status():
    proc = run_cli("solve", "--help")
    assert proc.returncode == 0
    assert "1 solved but infeasible" in " ".join(proc.stdout.split())


def _region_case(floor: int, applied=None, ok=True, base=(0.0, 0.0, 0.0), region=None):
    rng = np.random.default_rng(0)
    points = rng.uniform([-2, -1, 0.1], [2, 1.9, 1.0], size=(500, 3))
    floor_points = rng.uniform([-2, -1, 0], [2, 1.9, 0.01], size=(floor, 3))
    scene = SimpleNamespace(points=points, floor_points=floor_points)
    row = {"value": 0.0 if ok else 0.12, "ok": ok}
    if applied is not None:
        row["applied"] = applied
    result = SimpleNamespace(report={"base_region": row}, base=np.asarray(base))
    return scene, SimpleNamespace(base_region=region), result


@pytest.mark.parametrize(
    "case, expected",
    [
        (dict(floor=968, applied=False, base=(9.0, 0.5, 0.0)),
         "none applied (the scan has too little floor: 968 floor points); base 7.00 m outside "
         "the scanned area"),
        (dict(floor=0, applied=False), "none applied (the scan has no floor points)"),
        (dict(floor=0, applied=False, region="anywhere"), "none applied (base_region='anywhere')"),
        (dict(floor=0), "none applied (the scan has no floor points)"),  # resolved here
        (dict(floor=968, applied=True), "inside"),
        (dict(floor=968, applied=True, ok=False), "12.0 cm outside"),
    ],
)  # fmt: skip
def test_region_line(case, expected):
    assert cli.region_line(*_region_case(**case)) == expected


# ---------------------------------------------------------------------- argument errors


def test_help_lists_the_subcommands():
    proc = run_cli("--help")
    assert proc.returncode == 0
    for command in ("demo", "solve", "bench"):
        assert command in proc.stdout


@pytest.mark.parametrize(
    "args, message",
    [
        (["solve", "missing.ply", "--target", "1,2,0.5"], "no such file"),
        (["solve", "{ply}", "--target", "1,2"], "--target: expected 3 numbers"),
        (["solve", "{ply}", "--target", "a,b,c"], "--target: expected comma-separated numbers"),
        (["solve", "{ply}", "--target", "1,2,0.5", "--robot", "r2d2"], "unknown robot 'r2d2'"),
        (["solve", "{ply}", "--target", "1,2,0.5", "--start", "0,0"], "start must be 6"),
        (["solve", "{ply}", "--target", "1,2,0.5", "--mjcf", "{ply}"], "--keypoint-site"),
        (["solve", "{ply}"], "required: --target"),
        (["demo", "--robot", "r2d2"], "invalid choice: 'r2d2'"),
        (["demo", "--seed", "-3"], "integer >= 0"),
        (["fly"], "invalid choice: 'fly'"),
    ],
)
def test_bad_arguments_in_process(args, message, room_ply, capsys):
    args = [a.replace("{ply}", str(room_ply[0])) for a in args]
    code = _main(args)
    err = capsys.readouterr().err
    assert code == 2
    lines = error_lines(err)
    assert len(lines) == 1 and message in lines[0], err
    assert "Traceback" not in err


def _main(args) -> int:
    try:
        return cli.main(args)
    except SystemExit as exit_:  # argparse errors
        return exit_.code


def test_start_outside_joint_limits(room_ply, capsys):
    start = "0,0,0,5.0,0,0"  # joint_lift's range is [0, 1.1]
    code = _main(["solve", str(room_ply[0]), "--target", "1,2,0.5", "--start", start])
    lines = error_lines(capsys.readouterr().err)
    assert code == 2 and len(lines) == 1
    assert "joint_lift" in lines[0] and "outside its limits" in lines[0]


def test_negative_numbers_need_no_equals_sign():
    args = cli.build_parser().parse_args(
        cli._join_negative_values(["solve", "s.ply", "--target", "-1,-2,0.5"])
    )
    assert cli.parse_floats("--target", args.target, 3) == [-1.0, -2.0, 0.5]


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("corrupt.ply", b"this is not a ply file\n", "corrupt.ply: "),
        ("scene.foo", b"1 2 3\n", "unknown extension"),
    ],
)
def test_unreadable_scene_subprocess(tmp_path, name, content, message):
    path = tmp_path / name
    path.write_bytes(content)
    proc = run_cli("solve", path, "--target", "1,2,0.5")
    assert proc.returncode == 2, proc.stderr
    lines = error_lines(proc.stderr)
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_debug_shows_the_traceback(tmp_path):
    path = tmp_path / "scene.foo"
    path.write_bytes(b"1 2 3\n")
    proc = run_cli("--debug", "solve", path, "--target", "1,2,0.5")
    assert proc.returncode != 0
    assert "Traceback" in proc.stderr and "unknown extension" in proc.stderr


# ---------------------------------------------------------------------- bench


def test_bench_without_benchmarks_exits_2(tmp_path):
    proc = run_cli("bench", "--root", tmp_path)
    assert proc.returncode == 2
    lines = error_lines(proc.stderr)
    assert len(lines) == 1 and "benchmarks not found" in lines[0]


def test_bench_runs_the_benchmarks_module(tmp_path):
    pkg = tmp_path / "benchmarks"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "run.py").write_text(
        "import sys\nprint('ran with', sys.argv[1:])\nsys.exit(0 if '--quick' in sys.argv else 3)\n"
    )
    proc = run_cli("bench", "--quick", "--root", tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "ran with ['--quick']" in proc.stdout
    assert run_cli("bench", "--root", tmp_path).returncode == 3
