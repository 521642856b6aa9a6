"""The ``motojax`` command line: one real ``solve`` in a subprocess (it compiles, ~1-2 min), the
demo in-process on the session robot (its program is shared with test_viz), and argument errors,
which end before anything compiles."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

import motojax as mj
from motojax import cli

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


# ---------------------------------------------------------------------- the one real solve


def test_solve_writes_json_plot_and_glb(room_ply, tmp_path, stretch):
    path, target = room_ply
    start = np.array([target[0] - 1.2, target[1] - 0.2, -0.5, 0.3, 0.1, 0.0])
    out, png, glb = tmp_path / "r.json", tmp_path / "r.png", tmp_path / "r.glb"
    proc = run_cli(
        "solve", path, "--target", ",".join(map(str, target)), "--robot", "stretch",
        "--start", ",".join(map(str, start)), "--out", out, "--plot", png, "--glb", glb,
        timeout=900,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    for key in ("base x, y, yaw", "reach error", "clearance", "margin radius", "feasible"):
        assert key in proc.stdout
    data = json.loads(out.read_text())
    required = ("base", "arm", "q", "feasible", "reason", "reach_error", "clearance", "radius")
    for key in (*required, "terms", "trajectory", "stats"):
        assert key in data, key
    assert isinstance(data["feasible"], bool) and isinstance(data["reason"], str)
    assert len(data["q"]) == stretch.dof and len(data["base"]) == 3
    assert data["q"] == data["base"] + data["arm"]
    traj = np.asarray(data["trajectory"])
    assert traj.ndim == 2 and traj.shape[1] == stretch.dof
    assert traj.shape[0] == mj.SolverConfig().trajectory_steps + 1
    np.testing.assert_allclose(traj[0], start, atol=1e-5)
    tol = mj.SolverConfig().reach_tol
    if data["feasible"]:
        assert data["reach_error"] <= tol and data["reason"] == ""
    else:
        assert data["reason"]
    assert set(data["terms"]) >= {"keypoint", "collision", "smoothness", "margin"}
    assert data["stats"]["compile_seconds"] > 0
    assert png.stat().st_size > 10_000
    reloaded = trimesh.load(glb)
    assert any(name.startswith("robot_") for name in reloaded.geometry)


# ---------------------------------------------------------------------- demo, in-process


def test_demo_in_process(stretch, tmp_path):
    result, table = cli.demo(stretch, tmp_path / "demo", seed=0)
    data = json.loads((tmp_path / "demo" / "result.json").read_text())
    assert data["target_name"] == cli.DEMO_TARGETS[0]
    assert data["robot"] == "stretch" and len(data["q"]) == stretch.dof
    assert (tmp_path / "demo" / "docking.png").stat().st_size > 10_000
    assert result.feasible, result.reason
    assert "feasible" in table and "yes" in table


@pytest.mark.slow
def test_demo_subprocess(tmp_path):
    proc = run_cli("demo", "--out", tmp_path, timeout=900)
    assert proc.returncode == 0, proc.stderr
    assert cli.COMPILE_NOTE in proc.stderr
    assert (tmp_path / "result.json").is_file() and (tmp_path / "docking.png").is_file()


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
