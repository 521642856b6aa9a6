"""The independent reference judge and the oracle (``benchmarks.reference``, ``benchmarks.oracle``):
closed-form distances against hand-computed ones, the judge against brute-force surface samples,
touch-manifold samples that touch, and labels of a trivially solvable and two impossible
problems."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

import motojax as mj
from benchmarks import oracle, reference

SPHERE, CAPSULE = int(reference._SPHERE), int(reference._CAPSULE)
BOX, CYLINDER = int(reference._BOX), int(reference._CYLINDER)
BOUNDS = np.array([[-1.5, -1.5, 0.0], [1.5, 1.5, 2.0]])

BALL_ROBOT = """
<mujoco model="ball">
  <worldbody>
    <body name="bx"><joint name="base_x" type="slide" axis="1 0 0" range="-5 5"/>
      <inertial pos="0 0 0" mass="0.1" diaginertia="1e-3 1e-3 1e-3"/>
      <body name="by"><joint name="base_y" type="slide" axis="0 1 0" range="-5 5"/>
        <inertial pos="0 0 0" mass="0.1" diaginertia="1e-3 1e-3 1e-3"/>
        <body name="base"><joint name="base_yaw" type="hinge" axis="0 0 1" range="-3.2 3.2"/>
          <geom name="ball" type="sphere" size="0.1" pos="0 0 0.5"/>
          <body name="arm">
            <joint name="reach" type="slide" axis="1 0 0" range="0 0.5"/>
            <geom name="rod" type="capsule" fromto="0.2 0 0.5 0.6 0 0.5" size="0.02"/>
            <site name="tip" pos="0.65 0 0.5"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>"""


@pytest.mark.parametrize(
    "kind, size, point, expected",
    [
        (SPHERE, (0.1, 0, 0), (0.3, 0, 0), 0.2),
        (SPHERE, (0.1, 0, 0), (0.05, 0, 0), -0.05),
        (BOX, (0.1, 0.2, 0.3), (0.5, 0, 0), 0.4),
        (BOX, (0.1, 0.2, 0.3), (0.2, 0.3, 0), math.hypot(0.1, 0.1)),
        (BOX, (0.1, 0.2, 0.3), (0.2, 0.3, 0.4), math.sqrt(0.03)),
        (BOX, (0.1, 0.2, 0.3), (0.0, 0.0, 0.0), -0.1),
        (CAPSULE, (0.05, 0.2, 0), (0, 0, 0.5), 0.25),
        (CAPSULE, (0.05, 0.2, 0), (0.3, 0, 0.1), 0.25),
        (CYLINDER, (0.1, 0.2, 0), (0.3, 0, 0), 0.2),
        (CYLINDER, (0.1, 0.2, 0), (0, 0, 0.5), 0.3),
        (CYLINDER, (0.1, 0.2, 0), (0.2, 0, 0.3), math.hypot(0.1, 0.1)),
        (CYLINDER, (0.1, 0.2, 0), (0.05, 0, 0.15), -0.05),
    ],
)
def test_primitive_distance_matches_hand_computed(kind, size, point, expected):
    d, near = reference.primitive_distance(kind, np.array(size), np.array([point]))
    assert d[0] == pytest.approx(expected, abs=1e-9)
    if expected > 0:  # the nearest point lies on the solid, at that distance
        assert np.linalg.norm(near[0] - point) == pytest.approx(expected, abs=1e-9)


@pytest.fixture(scope="module")
def ball_robot():
    return mj.Robot.from_mjcf(BALL_ROBOT, keypoint_sites=["tip"], margin=(0.3, 1.5))


def test_judge_on_a_tiny_scene(ball_robot):
    # base at (1, 0), arm slid 0.1: ball centre (1, 0, 0.5), rod axis x in [1.3, 1.7], tip 1.75
    q = np.array([1.0, 0.0, 0.0, 0.1])
    points = np.array([[1.0, 0.3, 0.5], [1.5, 0.0, 0.62], [3.0, 3.0, 3.0]])
    v = reference.judge(ball_robot, points, (1.75, 0.0, 0.5), q, contact_radius=0.0)
    # ball: 0.3 - 0.1 = 0.2; rod: 0.12 - 0.02 = 0.10 (the nearer)
    assert v["clearance"] == pytest.approx(0.10, abs=1e-9)
    assert v["closest_geom"] == "rod"
    assert v["reach_error"] == pytest.approx(0.0, abs=1e-9)
    assert v["radius"] == pytest.approx(0.75, abs=1e-9)
    assert v["feasible"], v["reason"]
    # the contact ball (0.3 m around the tip) hides the rod's end: the nearest rod surface
    # point outside it is on the rod's top line (z = 0.52) at the ball's edge
    v = reference.judge(ball_robot, points, (1.75, 0.0, 0.5), q, contact_radius=0.3)
    x_edge = 1.75 - math.sqrt(0.3**2 - 0.02**2)  # the last rod top-line point outside
    expected = math.hypot(1.5 - x_edge, 0.62 - 0.52)
    assert v["clearance"] == pytest.approx(expected, abs=3e-3)
    # a cloud point inside the ball is a collision, whatever the unsigned field would say
    inside = np.vstack([points, [[1.02, 0.0, 0.5]]])
    v = reference.judge(ball_robot, inside, (1.75, 0.0, 0.5), q)
    assert v["clearance"] < 0 and not v["feasible"] and "clearance" in v["reason"]
    v = reference.judge(ball_robot, points, (1.75, 0.0, 0.5), [1.0, 0.0, 0.0, 0.7])
    assert not v["limits_ok"] and "limit" in v["reason"]


def test_judge_matches_dense_surface_samples(stretch):
    """Random Stretch poses by a table-like sheet of points: the judge's per-geom clearance
    equals brute force over dense surface samples (within the samples' spacing)."""
    rng = np.random.default_rng(0)
    g = np.mgrid[-0.5:0.5:0.01, -0.4:0.4:0.01].reshape(2, -1).T
    sheet = np.column_stack([g, np.full(len(g), 0.75)])
    target = np.array([0.0, -0.4, 0.75])
    judge = reference.Judge(stretch, sheet, target, contact_radius=0.1)
    tree = cKDTree(sheet)
    for _ in range(4):
        q = rng.uniform(stretch.lower, stretch.upper)
        q[:2] = rng.uniform(-0.9, 0.9, 2)
        d = judge.model.forward(q)
        for geom in judge.model.geoms:
            x, R = np.array(d.geom_xpos[geom.id]), np.array(d.geom_xmat[geom.id]).reshape(3, 3)
            exact = reference.geom_clearance(geom, x, R, judge.cloud, target, 0.1)
            surf = x + geom.surface() @ R.T
            surf = surf[np.linalg.norm(surf - target, axis=1) > 0.1]
            brute = min(float(tree.query(surf)[0].min()), reference.FAR)
            if exact >= 0:  # brute force has no inside
                assert exact <= brute + 1e-6 and exact >= brute - 4e-3, geom.name


@pytest.fixture(scope="module")
def sampler(stretch):
    return oracle.Sampler(stretch, batch=512)


def test_lift_is_found(stretch, sampler):
    assert stretch.joint_names[sampler.lift] == "joint_lift"
    assert sampler.gain == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize("z", [0.3, 0.8, 1.2])
def test_touch_samples_touch(stretch, sampler, z):
    target = np.array([0.4, -0.3, z])
    q = sampler.poses(sampler.draw(np.random.default_rng(1), 512), target)
    model = reference.RobotModel(stretch)
    reach_mj = [np.linalg.norm(model.keypoint(qi) - target) for qi in q[:32]]
    kp = np.asarray(oracle._keypoints(stretch, q.astype(np.float32)))[:, 0]
    assert np.linalg.norm(kp - target, axis=1).max() < 0.02
    assert max(reach_mj) < 0.02
    assert np.all(q[:, 3:] >= stretch.lower[3:] - 1e-6)
    assert np.all(q[:, 3:] <= stretch.upper[3:] + 1e-6)


def _cube(centre, half, spacing=0.01):
    g = np.arange(-half, half + 1e-9, spacing)
    a, b = np.meshgrid(g, g)
    a, b = a.ravel(), b.ravel()
    faces = []
    for axis in range(3):
        for sign in (-1, 1):
            p = np.zeros((len(a), 3))
            p[:, axis] = sign * half
            others = [i for i in range(3) if i != axis]
            p[:, others[0]], p[:, others[1]] = a, b
            faces.append(p)
    return np.concatenate(faces) + centre


def _table_points():
    g = np.mgrid[-0.6:0.6:0.01, 0.0:0.8:0.01].reshape(2, -1).T
    return np.column_stack([g, np.full(len(g), 0.74)]).astype(np.float32)


SIZES = {"samples": 2048, "judged": 20, "refined": 1, "refine_evals": 20}


def _label(stretch, sampler, points, target):
    scene = mj.Scene.from_points(points, voxel_size=0.04, bounds=BOUNDS)
    return oracle.label(
        stretch, scene, np.asarray(target), mj.SolverConfig(), sampler=sampler, **SIZES
    )


def test_oracle_labels_an_edge_of_a_table_solvable(stretch, sampler):
    lab = _label(stretch, sampler, _table_points(), (0.0, 0.03, 0.76))
    assert lab["solvable"], lab["reason"]
    assert lab["best_verdict"]["feasible"] and lab["best_clearance"] >= 0.02
    assert lab["reason"] == ""


def test_oracle_labels_a_target_in_a_closed_box_unsolvable(stretch, sampler):
    points = np.vstack([_table_points(), _cube(np.array([0.0, 0.3, 0.9]), 0.15)])
    lab = _label(stretch, sampler, points, (0.0, 0.3, 0.9))
    assert not lab["solvable"]
    assert "clearance" in lab["reason"], lab["reason"]


def test_oracle_labels_a_target_in_the_air_unsolvable(stretch, sampler):
    lab = _label(stretch, sampler, _table_points(), (0.0, -0.5, 5.0))
    assert not lab["solvable"]
    assert "out of reach" in lab["reason"], lab["reason"]


@pytest.mark.slow  # compiles the default solver and the SciPy objective (minutes on 2 cores)
@pytest.mark.parametrize("name", ["oracle", "generalisation"])
def test_quick_benchmark_writes_results(tmp_path, name):
    import importlib

    module = importlib.import_module(f"benchmarks.{name}")
    record = module.main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / f"{name}-{record['backend']}.json").exists()
    assert record["rows"] and record["summary"]["problems"] == len(record["rows"])
    assert 0.0 <= record["summary"]["solvable"] <= 1.0
