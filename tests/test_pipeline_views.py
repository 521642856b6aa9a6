"""RGB-D views -> target keypoint -> docking, end to end: frames rendered from a procedural
scene around one of its targets, written in the ``dock-views`` folder layout, then docked
through ``dock_from_views`` and through the command; and the loader's one-line errors."""

from __future__ import annotations

import argparse
import json

import numpy as np
import open3d as o3d
import pytest
from conftest import SMALL
from PIL import Image

import motojax as mj
from motojax import keypoints as kp
from motojax import pipeline

WIDTH, HEIGHT = 160, 120
K_CAM = np.array([[140.0, 0, (WIDTH - 1) / 2], [0, 140.0, (HEIGHT - 1) / 2], [0, 0, 1]])
TAU = 0.03
SCENE, TARGET = "table_room", "mug_side"


# --------------------------------------------------------------------------------------------
# Rendered frames and the folder layout


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera-to-world pose, OpenCV frame: z towards target, x right, y down (world z up)."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = eye
    return T


def raycaster(mesh) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(mesh.vertices.astype(np.float32)),
        o3d.core.Tensor(mesh.faces.astype(np.uint32)),
    )
    return scene


def render(mesh, caster, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 shaded face colours and (H, W) z-depth (m, 0 on a miss)."""
    # Open3D's ray for pixel c goes through c + 0.5; shift the centre to the OpenCV convention.
    K_o3d = K_CAM + np.array([[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]])
    rays = caster.create_rays_pinhole(
        o3d.core.Tensor(K_o3d), o3d.core.Tensor(np.linalg.inv(T_world_cam)), WIDTH, HEIGHT
    )
    hit = caster.cast_rays(rays)
    depth = hit["t_hit"].numpy().astype(np.float64)  # ray directions have unit camera z
    seen = np.isfinite(depth)
    face = hit["primitive_ids"].numpy()[seen]
    shade = 0.5 + 0.5 * np.abs(mesh.face_normals[face] @ np.array([0.3, -0.4, 0.87]))
    rgb = np.full((HEIGHT, WIDTH, 3), 40, dtype=np.uint8)
    rgb[seen] = (np.asarray(mesh.visual.face_colors)[face, :3] * shade[:, None]).astype(np.uint8)
    depth[~seen] = 0.0
    return rgb, depth


def rendered_frames(scene_name=SCENE, target_name=TARGET, seed=0):
    """Four frames around a target, each looking at it from 0.9 m out and 0.5 m up, spread
    over 95 degrees about the direction its surface faces. Returns (target, frames)."""
    ps = mj.scenes.generate(scene_name, seed)
    target = ps.targets[ps.target_names.index(target_name)]
    caster = raycaster(ps.mesh)
    closest = caster.compute_closest_points(o3d.core.Tensor(target[None].astype(np.float32)))
    normal = ps.mesh.face_normals[closest["primitive_ids"].numpy()[0]]
    facing = np.arctan2(normal[1], normal[0])
    frames = []
    for azimuth in facing + np.deg2rad([-50, -20, 15, 45]):
        eye = target + np.array([0.9 * np.cos(azimuth), 0.9 * np.sin(azimuth), 0.5])
        T_world_cam = look_at(eye, target)
        rgb, depth = render(ps.mesh, caster, T_world_cam)
        frames.append(kp.Frame(rgb, depth, K_CAM, T_world_cam))
    return target, frames


def write_folder(folder, frames, depth_format="png"):
    """The dock-views layout: color_<i>.png, depth_<i>.png (uint16 mm) or .npy (m), one
    cameras.json with a shared K."""
    folder.mkdir(parents=True, exist_ok=True)
    views = {}
    for i, frame in enumerate(frames):
        Image.fromarray(frame.rgb).save(folder / f"color_{i}.png")
        if depth_format == "png":
            Image.fromarray(np.round(frame.depth * 1000).astype(np.uint16)).save(
                folder / f"depth_{i}.png"
            )
        else:
            np.save(folder / f"depth_{i}.npy", frame.depth)
        views[str(i)] = {"T_world_cam": frame.T_world_cam.tolist()}
    cameras = {"K": K_CAM.tolist(), "views": views}
    if depth_format == "png":
        cameras["depth_scale"] = 1000
    (folder / "cameras.json").write_text(json.dumps(cameras))
    return folder


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    target, frames = rendered_frames()
    folder = write_folder(tmp_path_factory.mktemp("views"), frames)
    return target, frames, folder


class RecordingSelector:
    """A stand-in VLM: the marks nearest the image centre (the frames look at the target);
    records every call."""

    def __init__(self):
        self.calls = []
        self.rule = kp.NearestToPixelSelector()

    def select(self, image, instruction, candidates, n):
        self.calls.append((image.copy(), instruction, np.asarray(candidates).copy(), n))
        return self.rule.select(image, instruction, candidates, n)


# --------------------------------------------------------------------------------------------
# The loop


def test_load_frames_round_trip(views):
    _, frames, folder = views
    names, loaded = pipeline.load_frames(folder)
    assert names == ["0", "1", "2", "3"]
    for frame, back in zip(frames, loaded, strict=True):
        np.testing.assert_array_equal(back.rgb, frame.rgb)
        np.testing.assert_allclose(back.depth, frame.depth, atol=6e-4)
        np.testing.assert_allclose(back.K, K_CAM)
        np.testing.assert_allclose(back.T_world_cam, frame.T_world_cam)


def test_dock_from_views_lands_on_the_target_and_docks(views, stretch):
    target, _, folder = views
    _, frames = pipeline.load_frames(folder)
    selector = RecordingSelector()
    config = mj.SolverConfig(**SMALL)
    result = pipeline.dock_from_views(
        stretch, frames, selector, "grasp the mug", config=config, tau=TAU
    )
    selection = result.stats["keypoint_selection"]
    tk = np.asarray(selection["target"])
    assert np.linalg.norm(tk - target) < TAU
    np.testing.assert_allclose(result.target, tk)
    assert selection["votes"] >= 3 and selection["tau"] == TAU
    # asked once per frame, in frame order, with the marked image and the instruction
    assert len(selector.calls) == len(frames) == len(selection["views"])
    for i, (image, instruction, candidates, n) in enumerate(selector.calls):
        view = selection["views"][i]
        assert view["view"] == i and instruction == "grasp the mug" and n == 1
        assert np.any(image != frames[i].rgb)  # the marks are drawn
        np.testing.assert_array_equal(candidates, view["candidates"])
        assert len(view["selected"]) == 1 and view["agreement"] == 1.0
    assert result.feasible, result.reason
    json.dumps(result.to_dict())  # the selection is JSON-ready


def _cli(argv):
    """The dock-views command through motojax's parser when it is registered, else its own."""
    from motojax import cli

    parser = cli.build_parser()
    if "dock-views" not in parser._subparsers._group_actions[0].choices:
        parser = argparse.ArgumentParser(prog="motojax")
        pipeline.add_parser(parser.add_subparsers(dest="command"))
        args = parser.parse_args(argv)
        return args.func(args)
    return cli.main(argv)


def test_dock_views_command_writes_the_result_and_pictures(views, tmp_path, capsys):
    target, frames, folder = views
    config = tmp_path / "small.json"
    config.write_text(json.dumps(SMALL))
    out = tmp_path / "out"
    argv = ["dock-views", str(folder), "--robot", "stretch", "--hint", "mug"]
    assert _cli([*argv, "--config", str(config), "--out", str(out), "-q"]) == 0
    written = json.loads((out / "result.json").read_text())
    tk = np.asarray(written["stats"]["keypoint_selection"]["target"])
    assert np.linalg.norm(tk - target) < TAU
    assert written["feasible"] and written["robot"] == "stretch"
    for i in range(len(frames)):
        marked = np.asarray(Image.open(out / f"marked_{i}.png"))
        assert marked.shape == (HEIGHT, WIDTH, 3) and np.any(marked != frames[i].rgb)
    assert (out / "docking.png").stat().st_size > 10_000
    assert "wrote" in capsys.readouterr().out


def test_a_wrong_view_is_outvoted(views):
    """Eq. 5: one frame's selector picks the mark farthest from the target; the other three
    agree, and TK stays on the target."""
    target, frames, _ = views

    class OneWrong:
        calls = 0

        def select(self, image, instruction, candidates, n):
            self.calls += 1
            order = kp.NearestToPixelSelector().select(image, instruction, candidates, 99)
            return order[-n:] if self.calls == 2 else order[:n]

    chosen = pipeline.target_from_views(frames, OneWrong(), tau=TAU)
    assert np.linalg.norm(chosen.point - target) < TAU
    assert chosen.count == 3
    np.testing.assert_allclose(chosen.keypoint.per_view_agreement, [1, 0, 1, 1])
    hinted = pipeline.target_from_views(frames, target, tau=TAU)  # a 3-D hint as the selector
    assert np.linalg.norm(hinted.point - target) < TAU


def test_frame_features_and_masks_are_used():
    """A frame's own masks replace the depth segments: one mask around the image centre only
    proposes there."""
    _, frames = rendered_frames()
    frame = frames[0]
    masks = np.zeros((1, HEIGHT, WIDTH), dtype=bool)
    masks[0, 50:70, 70:90] = True
    own = kp.Frame(frame.rgb, frame.depth, frame.K, frame.T_world_cam, masks=masks)
    proposals = kp.propose_frame(own)
    assert len(proposals.pixels) >= 1
    assert np.all(masks[0, proposals.pixels[:, 1], proposals.pixels[:, 0]])


def test_dual_arm_choice(dual_piper):
    home = dual_piper.home()
    kps = np.asarray(dual_piper.keypoints(home))
    tk = kps[1] + np.array([0.0, 0.0, 0.05])  # just above the second arm's keypoint
    arm, distances = pipeline._choose_arm(dual_piper, tk, "pick", None, None, None)
    assert arm == dual_piper.arm_names[1] and set(distances) == set(dual_piper.arm_names)
    full = {dual_piper.arm_names[1]: "cup", dual_piper.arm_names[0]: "empty"}
    arm, _ = pipeline._choose_arm(dual_piper, tk, "pick", None, full, None)
    assert arm == dual_piper.arm_names[0]


# --------------------------------------------------------------------------------------------
# Bad inputs: one line each, naming the file or field and the value


def _break(folder, how):
    cameras = json.loads((folder / "cameras.json").read_text())
    if how == "missing depth":
        (folder / "depth_2.png").unlink()
    elif how == "not rigid":
        T = np.asarray(cameras["views"]["1"]["T_world_cam"])
        T[:3, :3] *= 1.1
        cameras["views"]["1"]["T_world_cam"] = T.tolist()
    elif how == "millimetres":
        del cameras["depth_scale"]
    elif how == "no camera":
        del cameras["views"]["3"]
    elif how == "size":
        Image.fromarray(np.zeros((60, 80, 3), np.uint8)).save(folder / "color_0.png")
    elif how == "orphan depth":
        np.save(folder / "depth_9.npy", np.ones((HEIGHT, WIDTH)))
    (folder / "cameras.json").write_text(json.dumps(cameras))


BAD = [
    ("missing depth", r"color_2\.png: no depth image \(depth_2\.png or depth_2\.npy\)"),
    ("not rigid", r"cameras\.json views\['1'\]\.T_world_cam must be a rigid 4x4 .*got \[\["),
    (
        "millimetres",
        r"depth_0\.png / depth_scale 1 must be z-depth in metres: its median valid depth \d{4} "
        r"is outside the plausible 0\.05-20\.0 m \(set \"depth_scale\" in cameras\.json",
    ),
    ("no camera", r"cameras\.json: views has no camera '3' for color_3\.png"),
    ("size", r"depth_0\.png is \(120, 160\) pixels but color_0\.png is \(60, 80\)"),
    ("orphan depth", r"depth_9\.npy: no colour image color_9\.png"),
]


@pytest.mark.parametrize("how,message", BAD, ids=[b[0] for b in BAD])
def test_bad_folders(views, tmp_path, how, message):
    _, frames, _ = views
    folder = write_folder(tmp_path / "views", frames)
    _break(folder, how)
    with pytest.raises(ValueError, match=message) as err:
        pipeline.load_frames(folder)
    assert "\n" not in str(err.value)


def test_npy_depth_in_metres_and_frame_units(views, tmp_path):
    _, frames, _ = views
    names, loaded = pipeline.load_frames(write_folder(tmp_path / "npy", frames, "npy"))
    np.testing.assert_array_equal(loaded[1].depth, frames[1].depth)
    f = frames[0]
    with pytest.raises(ValueError, match=r"depth must be z-depth in metres.*millimetres"):
        kp.Frame(f.rgb, f.depth * 1000, f.K, f.T_world_cam)
    with pytest.raises(ValueError, match="selector must be a keypoints.Selector or a 3-D point"):
        pipeline.target_from_views(frames, "the mug")

    class OutOfRange:
        def select(self, image, instruction, candidates, n):
            return [99]

    with pytest.raises(ValueError, match=r"selector returned \[99\] for frame 0, which has"):
        pipeline.target_from_views(frames, OutOfRange())
