"""Seeded procedural household scenes: surface point clouds (no floor) with target keypoints.

Each scene is built as one trimesh mesh from boxes and cylinders (kept for ray-cast renders and
GLB export) and sampled on its surface: furniture and objects at about 1 cm spacing, walls at
4 cm and only on their faces that look into the room, at most ``MAX_POINTS`` points (the spacing
grows for large scenes). Faces resting on the floor are not sampled. World frame: metres, floor
``z = 0``, z up, the scene within about a 4 x 4 m area around the origin.

Every target of a feasible family is reachable by a mobile manipulator whose arm reaches heights
0.2-1.3 m and up to ~0.8 m horizontally from its base centre: it lies within ~0.25 m of an edge
or opening with free floor (no furniture within ~0.5 m) on that side. ``enclosed_box`` and
``dense_clutter`` are impossible problems on purpose.

    scene = generate("shelf", seed=3)
    scene.points      # (N, 3) float32
    scene.targets     # (n, 3) with names scene.target_names
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:  # trimesh (~0.5 s to import) is imported where scenes are built
    import trimesh

MAX_POINTS = 60_000
_SPACING = 0.01  # furniture and objects
_WALL_SPACING = 0.04  # walls are far from the action; dense walls would eat the point budget
_WALL_H = 2.0
_WALL_T = 0.05
_SECTIONS = 32

_WOOD = (150, 111, 51, 255)
_WHITE = (235, 235, 230, 255)
_WALL = (200, 200, 205, 255)
_METAL = (120, 120, 130, 255)
_OBJECT_COLOURS = ((200, 60, 50, 255), (60, 120, 200, 255), (70, 170, 90, 255))


class ProceduralScene(NamedTuple):
    """A generated scene.

    name: family name. points: (N, 3) float32 surface points, no floor. mesh: the scene as one
    trimesh.Trimesh (face colours set). targets: (n, 3) float64 target keypoints.
    target_names: n names. seed: the seed it was generated from.
    """

    name: str
    points: np.ndarray
    mesh: trimesh.Trimesh
    targets: np.ndarray
    target_names: list[str]
    seed: int


class _Part(NamedTuple):
    mesh: trimesh.Trimesh
    spacing: float  # target sample spacing (m) on this part
    viewpoint: np.ndarray | None  # (3,) only faces looking towards it are sampled


class _Group(NamedTuple):
    """Parts and named targets in one frame."""

    parts: list[_Part]
    targets: list[tuple[str, np.ndarray]]


# -------------------------------------------------------------------- primitives


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    """(4, 4) T_parent_child: a yaw about z, then a translation."""
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = (x, y, z)
    return T


def _coloured(mesh: trimesh.Trimesh, colour: tuple[int, ...]) -> trimesh.Trimesh:
    mesh.visual.face_colors = colour
    return mesh


def _box(size: ArrayLike, centre: ArrayLike, colour: tuple[int, ...] = _WOOD) -> _Group:
    """An axis-aligned box of ``size`` (3,) centred at ``centre`` (3,)."""
    import trimesh

    mesh = trimesh.creation.box(extents=size, transform=_pose(*centre))
    return _Group([_Part(_coloured(mesh, colour), _SPACING, None)], [])


def _cylinder(
    radius: float, height: float, base: ArrayLike, colour: tuple[int, ...] = _WOOD
) -> _Group:
    """A closed vertical cylinder standing on ``base`` (3,)."""
    import trimesh

    T = _pose(base[0], base[1], base[2] + height / 2.0)
    mesh = trimesh.creation.cylinder(radius=radius, height=height, sections=_SECTIONS, transform=T)
    return _Group([_Part(_coloured(mesh, colour), _SPACING, None)], [])


def _merge(*groups: _Group) -> _Group:
    return _Group([p for g in groups for p in g.parts], [t for g in groups for t in g.targets])


def _moved(group: _Group, T: np.ndarray) -> _Group:
    """The group (meshes, viewpoints, targets) moved by ``T`` (4, 4)."""

    def point(p: np.ndarray) -> np.ndarray:
        return T[:3, :3] @ p + T[:3, 3]

    parts = [
        _Part(
            p.mesh.copy().apply_transform(T),
            p.spacing,
            None if p.viewpoint is None else point(p.viewpoint),
        )
        for p in group.parts
    ]
    return _Group(parts, [(n, point(p)) for n, p in group.targets])


def _with_target(group: _Group, name: str, p: ArrayLike) -> _Group:
    return _Group(group.parts, [*group.targets, (name, np.asarray(p, dtype=np.float64))])


# -------------------------------------------------------------------- furniture


def _table(length: float, width: float, height: float = 0.75) -> _Group:
    """A table centred on the origin, top surface at ``height``, four legs."""
    top_t, leg, inset = 0.04, 0.05, 0.06
    top = _box((length, width, top_t), (0.0, 0.0, height - top_t / 2.0))
    leg_h = height - top_t
    legs = [
        _box((leg, leg, leg_h), (sx * (length / 2 - inset), sy * (width / 2 - inset), leg_h / 2))
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]
    return _merge(top, *legs)


def _chair() -> _Group:
    """A chair facing +y (its back on the -y side), centred on the origin."""
    seat, seat_z, leg = 0.42, 0.45, 0.04
    legs = [
        _box((leg, leg, seat_z), (sx * (seat / 2 - leg), sy * (seat / 2 - leg), seat_z / 2))
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]
    top = _box((seat, seat, 0.04), (0.0, 0.0, seat_z + 0.02))
    back = _box((seat, 0.04, 0.45), (0.0, -seat / 2 + 0.02, seat_z + 0.04 + 0.225))
    return _merge(top, back, *legs)


def _wall(length: float, centre_xy: ArrayLike, yaw: float, viewpoint: ArrayLike) -> _Group:
    """A thin wall box of ``length`` along its local x, standing on the floor; only its faces
    looking towards ``viewpoint`` (3,) are sampled."""
    import trimesh

    T = _pose(centre_xy[0], centre_xy[1], _WALL_H / 2.0, yaw)
    mesh = _coloured(trimesh.creation.box(extents=(length, _WALL_T, _WALL_H), transform=T), _WALL)
    return _Group([_Part(mesh, _WALL_SPACING, np.asarray(viewpoint, dtype=np.float64))], [])


def _counter(rng: np.random.Generator, length: float, n_objects: int) -> _Group:
    """A 0.9 m counter, front face on y = 0 facing -y, back on y = 0.6, centred in x; a drawer
    with a handle at ~0.75 m; objects on the top near the front; an upper cabinet above."""
    height, depth = 0.9, 0.6
    body = _box((length, depth, height), (0.0, depth / 2, height / 2), _WHITE)
    drawer_x = rng.uniform(-length / 2 + 0.35, length / 2 - 0.35)
    handle_z = rng.uniform(0.72, 0.78)
    drawer = _box((0.5, 0.02, 0.18), (drawer_x, -0.01, handle_z), _WHITE)
    handle = _box((0.14, 0.025, 0.02), (drawer_x, -0.0325, handle_z), _METAL)
    handle = _with_target(handle, "drawer_handle", (drawer_x, -0.045, handle_z))
    cab_len = rng.uniform(0.8, length)
    cab_x = rng.uniform(-(length - cab_len) / 2, (length - cab_len) / 2)
    cabinet = _box((cab_len, 0.35, 0.55), (cab_x, depth - 0.175, 1.725), _WHITE)
    strip = (-length / 2 + 0.05, length / 2 - 0.05, 0.03, 0.25)  # within 0.25 m of the front
    objects = _objects_on(rng, n_objects, strip, height, prefix="counter_")
    return _merge(body, drawer, handle, cabinet, objects)


def _fridge(rng: np.random.Generator) -> _Group:
    """A 1.8 m fridge, 0.7 m wide and deep, door front on y = 0 facing -y, vertical handle
    protruding 4 cm from the door near its opening edge, centred at 0.9-1.1 m."""
    w, d, h, door_t = 0.7, 0.7, 1.8, 0.05
    body = _box((w, d - door_t, h), (0.0, door_t + (d - door_t) / 2, h / 2), _WHITE)
    door = _box((w - 0.01, door_t, h - 0.02), (0.0, door_t / 2, h / 2 + 0.01), _WHITE)
    hz = rng.uniform(0.9, 1.1)
    length = rng.uniform(0.3, 0.4)
    hx = w / 2 - 0.07
    bar = _box((0.025, 0.02, length), (hx, -0.03, hz), _METAL)
    stand = [_box((0.02, 0.02, 0.02), (hx, -0.01, hz + s * (length / 2 - 0.02))) for s in (-1, 1)]
    handle = _merge(bar, *stand)
    for name, dz in (("handle_low", -0.1), ("handle_mid", 0.0), ("handle_high", 0.1)):
        handle = _with_target(handle, f"fridge_{name}", (hx, -0.04, hz + dz))
    return _merge(body, door, handle)


def _bookshelf(rng: np.random.Generator) -> _Group:
    """A 1.8 m bookshelf, 0.35 m deep, opening on y = 0 facing -y; target objects near the
    opening on the shelves whose targets fall at 0.4-1.2 m, books behind and beside them."""
    width, depth, height, t = rng.uniform(0.8, 1.2), 0.35, 1.8, 0.02
    levels = np.linspace(0.05, height - t, int(rng.integers(5, 7)))
    sides = [
        _box((t, depth, height), (s * (width / 2 - t / 2), depth / 2, height / 2)) for s in (-1, 1)
    ]
    back = _box((width, t, height), (0.0, depth - t / 2, height / 2))
    boards = [
        _box((width - 2 * t, depth - t, t), (0.0, (depth - t) / 2, z - t / 2)) for z in levels
    ]
    gap = levels[1] - levels[0] - t
    contents = []
    for i, z in enumerate(levels[:-1]):
        contents.append(_shelf_contents(rng, width - 2 * t, z, gap, f"shelf{i}_"))
    return _merge(*sides, back, *boards, *contents)


def _shelf_contents(
    rng: np.random.Generator, inner_w: float, z: float, gap: float, prefix: str
) -> _Group:
    """A target object near the opening (when its target is at 0.4-1.2 m) and a few books."""
    books = []
    x = -inner_w / 2 + 0.01
    for _ in range(int(rng.integers(2, 6))):
        bw, bh = rng.uniform(0.03, 0.06), rng.uniform(0.6, 0.9) * gap
        books.append(_box((bw, 0.2, bh), (x + bw / 2, 0.12 + 0.1, z + bh / 2), _OBJECT_COLOURS[1]))
        x += bw + 0.005
    item = _Group([], [])
    size = np.array([rng.uniform(0.08, 0.14), rng.uniform(0.08, 0.12), rng.uniform(0.4, 0.7) * gap])
    if 0.4 <= z + size[2] / 2 <= 1.2:
        cx = rng.uniform(x + size[0] / 2 + 0.02, inner_w / 2 - size[0] / 2 - 0.01)
        cy = rng.uniform(0.04, 0.08) + size[1] / 2
        item = _box(size, (cx, cy, z + size[2] / 2), _OBJECT_COLOURS[0])
        item = _with_target(item, f"{prefix}box_front", (cx, cy - size[1] / 2, z + size[2] / 2))
    return _merge(*books, item)


# -------------------------------------------------------------------- objects


def _object(
    kind: str, rng: np.random.Generator, access: tuple[float, float]
) -> tuple[_Group, str, np.ndarray]:
    """One object standing on the origin (z = 0) with one target: a cylinder's side facing the
    ``access`` direction (2,), or a box's top centre. Returns it, the target's part name and
    the footprint's half extents (2,)."""
    colour = _OBJECT_COLOURS[int(rng.integers(len(_OBJECT_COLOURS)))]
    if kind == "box":
        size = (rng.uniform(0.08, 0.2), rng.uniform(0.06, 0.15), rng.uniform(0.05, 0.15))
        g = _with_target(_box(size, (0.0, 0.0, size[2] / 2), colour), "", (0.0, 0.0, size[2]))
        return g, "top", np.array(size[:2]) / 2
    r, h, frac = {
        "mug": (rng.uniform(0.04, 0.05), rng.uniform(0.09, 0.12), 0.5),
        "bottle": (rng.uniform(0.03, 0.04), rng.uniform(0.2, 0.3), 0.6),
        "can": (0.033, 0.12, 0.5),
    }[kind]
    side = (r * access[0], r * access[1], frac * h)
    cylinder = _cylinder(r, h, (0.0, 0.0, 0.0), colour)
    return _with_target(cylinder, "", side), "side", np.array([r, r])


def _objects_on(
    rng: np.random.Generator,
    n: int,
    region: tuple[float, float, float, float],
    z: float,
    access: tuple[float, float] = (0.0, -1.0),
    prefix: str = "",
    taken: list[tuple[float, float, float]] | None = None,
    kinds: tuple[str, ...] = ("mug", "box", "bottle", "can"),
) -> _Group:
    """Up to ``n`` non-overlapping objects whose footprints lie in ``region`` (xmin, xmax, ymin,
    ymax; at least 0.2 x 0.15 m) on a surface at height ``z``; ``taken`` (x, y, r) discs are
    avoided and extended. Cylinder targets face ``access`` (2,). Targets are named
    ``{prefix}{kind}_{part}``, with the object index after the kind when ``n > 1``."""
    taken = [] if taken is None else taken
    groups = []
    for i in range(n):
        kind = kinds[i % len(kinds)] if i < len(kinds) else kinds[int(rng.integers(len(kinds)))]
        obj, part, half = _object(kind, rng, access)
        name = f"{prefix}{kind}{i if n > 1 else ''}_{part}"
        r = float(np.hypot(*half))
        for _ in range(50):  # rejection sampling; a crowded region just gets fewer objects
            x = rng.uniform(region[0] + half[0], region[1] - half[0])
            y = rng.uniform(region[2] + half[1], region[3] - half[1])
            if all(math.hypot(x - xt, y - yt) > r + rt + 0.02 for xt, yt, rt in taken):
                taken.append((x, y, r))
                moved = _moved(obj, _pose(x, y, z))
                groups.append(_Group(moved.parts, [(name, p) for _, p in moved.targets]))
                break
    return _merge(*groups)


# -------------------------------------------------------------------- finishing


def _finish(name: str, seed: int, group: _Group, rng: np.random.Generator) -> ProceduralScene:
    """Concatenate the parts and sample their surfaces into at most MAX_POINTS points."""
    import trimesh

    mesh = trimesh.util.concatenate([p.mesh for p in group.parts])
    weight = np.concatenate([_face_weights(p) for p in group.parts])
    count = int(min(MAX_POINTS, math.ceil(weight.sum())))
    points, _ = trimesh.sample.sample_surface(mesh, count, face_weight=weight, seed=rng)
    names = [n for n, _ in group.targets]
    targets = np.array([p for _, p in group.targets], dtype=np.float64).reshape(-1, 3)
    points = np.asarray(points, dtype=np.float32)  # a plain array, not trimesh's TrackedArray
    return ProceduralScene(name, points, mesh, targets, names, seed)


def _face_weights(part: _Part) -> np.ndarray:
    """Expected samples per face: area / spacing², zero for faces resting on the floor (never
    seen) and, with a viewpoint, for faces looking away from it."""
    m = part.mesh
    w = m.area_faces / part.spacing**2
    on_floor = (m.face_normals[:, 2] < -0.99) & (m.triangles_center[:, 2] < 1e-3)
    w[on_floor] = 0.0
    if part.viewpoint is not None:
        facing = np.einsum("ij,ij->i", m.face_normals, part.viewpoint - m.triangles_center)
        w[facing <= 0.0] = 0.0
    return w


def _room_walls(half: float = 2.0) -> _Group:
    """Four walls whose inner faces bound the square |x|, |y| <= ``half``."""
    c = half + _WALL_T / 2
    eye = (0.0, 0.0, 1.0)
    length = 2 * half + 2 * _WALL_T
    return _merge(
        _wall(length, (0.0, c), 0.0, eye),
        _wall(length, (0.0, -c), 0.0, eye),
        _wall(length, (c, 0.0), math.pi / 2, eye),
        _wall(length, (-c, 0.0), math.pi / 2, eye),
    )


# -------------------------------------------------------------------- families


def table_room(seed: int = 0) -> ProceduralScene:
    """A 4 x 4 m room (walls, no floor or ceiling) with a table away from the walls, a mug and a
    box on it. Targets: mug_side, table_edge, box_top."""
    rng = np.random.default_rng(seed)
    length, width = rng.uniform(0.8, 1.4), rng.uniform(0.6, 0.9)
    # the mug near the front (-y) edge, the box near the back, the edge target at the -x end
    xs = (-0.15, length / 2 - 0.05)
    mug = _objects_on(rng, 1, (*xs, -width / 2 + 0.03, -width / 2 + 0.2), 0.75, kinds=("mug",))
    box_region = (*xs, width / 2 - 0.25, width / 2 - 0.02)
    box = _objects_on(rng, 1, box_region, 0.75, (0.0, 1.0), kinds=("box",))
    edge = _with_target(_Group([], []), "table_edge", (-length / 2 + 0.06, 0.0, 0.75))
    local = _merge(_table(length, width), mug, box, edge)
    # half-diagonal <= 0.83 m and |centre| <= 0.35 m keep >= 0.8 m of floor to every wall
    T = _pose(rng.uniform(-0.35, 0.35), rng.uniform(-0.35, 0.35), 0.0, rng.uniform(0, math.pi))
    return _finish("table_room", seed, _merge(_moved(local, T), _room_walls()), rng)


def counter_wall(seed: int = 0) -> ProceduralScene:
    """A 0.9 m kitchen counter (1.5-2.5 m long) against a wall, objects near its front edge, a
    drawer handle at ~0.75 m and an upper cabinet; random yaw."""
    rng = np.random.default_rng(seed)
    length = rng.uniform(1.5, 2.5)
    counter = _counter(rng, length, int(rng.integers(2, 5)))
    wall = _wall(length + 1.0, (0.0, 0.6 + _WALL_T / 2), 0.0, (0.0, -1.0, 1.0))
    T = _pose(0.0, 0.0, 0.0, rng.uniform(0, 2 * math.pi)) @ _pose(
        rng.uniform(-0.3, 0.3), rng.uniform(0.3, 0.7)
    )
    return _finish("counter_wall", seed, _moved(_merge(counter, wall), T), rng)


def shelf(seed: int = 0) -> ProceduralScene:
    """A 1.8 m bookshelf against a wall, opening to a random side, objects inside; targets on
    objects near the opening at 0.4-1.2 m."""
    rng = np.random.default_rng(seed)
    case = _bookshelf(rng)
    wall = _wall(3.0, (0.0, 0.35 + _WALL_T / 2), 0.0, (0.0, -1.0, 1.0))
    T = _pose(0.0, 0.0, 0.0, rng.uniform(0, 2 * math.pi)) @ _pose(
        rng.uniform(-0.4, 0.4), rng.uniform(0.3, 0.8)
    )
    return _finish("shelf", seed, _moved(_merge(case, wall), T), rng)


def fridge(seed: int = 0) -> ProceduralScene:
    """A fridge against a wall with a vertical door handle at 0.9-1.1 m; targets on the
    handle; random yaw."""
    rng = np.random.default_rng(seed)
    wall = _wall(2.5, (0.0, 0.7 + _WALL_T / 2), 0.0, (0.0, -1.0, 1.0))
    T = _pose(0.0, 0.0, 0.0, rng.uniform(0, 2 * math.pi)) @ _pose(
        rng.uniform(-0.4, 0.4), rng.uniform(0.3, 0.8)
    )
    return _finish("fridge", seed, _moved(_merge(_fridge(rng), wall), T), rng)


def cluttered_table(seed: int = 0) -> ProceduralScene:
    """A table crowded with objects, 2-4 chairs on three of its sides; targets on the objects
    near the free (-y) side."""
    rng = np.random.default_rng(seed)
    length, width = rng.uniform(1.2, 1.8), rng.uniform(0.7, 1.0)
    taken: list[tuple[float, float, float]] = []
    front = (-length / 2 + 0.1, length / 2 - 0.1, -width / 2 + 0.03, -width / 2 + 0.25)
    rest = (-length / 2 + 0.03, length / 2 - 0.03, -width / 2 + 0.03, width / 2 - 0.03)
    targets = _objects_on(rng, int(rng.integers(2, 4)), front, 0.75, taken=taken)
    clutter = _objects_on(rng, int(rng.integers(5, 10)), rest, 0.75, taken=taken)
    clutter = _Group(clutter.parts, [])  # objects behind the front row are obstacles only
    slots = [  # (x, y, yaw): chairs face the table, partly tucked under it
        (-length / 4, width / 2 + 0.15, math.pi),
        (length / 4, width / 2 + 0.15, math.pi),
        (-length / 2 - 0.15, 0.0, -math.pi / 2),
        (length / 2 + 0.15, 0.0, math.pi / 2),
    ]
    chosen = rng.choice(len(slots), size=int(rng.integers(2, 5)), replace=False)
    chairs = [_moved(_chair(), _pose(slots[i][0], slots[i][1], 0.0, slots[i][2])) for i in chosen]
    local = _merge(_table(length, width), targets, clutter, *chairs)
    T = _pose(rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 0.0, rng.uniform(0, 2 * math.pi))
    return _finish("cluttered_table", seed, _moved(local, T), rng)


def kitchen(seed: int = 0) -> ProceduralScene:
    """The demo kitchen: a counter against the back wall, a fridge beside it, a table in the
    room. Targets on the counter objects, the drawer handle, the fridge handle and the table."""
    rng = np.random.default_rng(seed)
    counter = _moved(_counter(rng, 1.8, 3), _pose(-0.9, 1.3))
    fridge_ = _moved(_fridge(rng), _pose(0.65, 1.2))
    wall = _wall(4.0, (0.0, 1.9 + _WALL_T / 2), 0.0, (0.0, 0.0, 1.0))
    length, width = 1.2, 0.8
    front = (-0.45, 0.45, -width / 2 + 0.03, -width / 2 + 0.25)
    table_objects = _objects_on(rng, 2, front, 0.75, prefix="table_")
    table = _moved(_merge(_table(length, width), table_objects), _pose(-0.3, -0.6))
    return _finish("kitchen", seed, _merge(counter, fridge_, wall, table), rng)


# -------------------------------------------------------------------- impossible problems


def enclosed_box(seed: int = 0) -> ProceduralScene:
    """A closed box (all six faces sampled) on a table; the target is the box centre, which no
    arm can reach without passing through the box."""
    rng = np.random.default_rng(seed)
    length, width = rng.uniform(0.8, 1.4), rng.uniform(0.6, 0.9)
    size = rng.uniform(0.2, 0.35, size=3)
    centre = (rng.uniform(-0.2, 0.2), -width / 2 + size[1] / 2 + 0.05, 0.75 + size[2] / 2)
    box = _with_target(_box(size, centre, _OBJECT_COLOURS[0]), "box_centre", centre)
    T = _pose(rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 0.0, rng.uniform(0, 2 * math.pi))
    return _finish("enclosed_box", seed, _moved(_merge(_table(length, width), box), T), rng)


def dense_clutter(seed: int = 0) -> ProceduralScene:
    """A target on a pedestal amid a 0.25 m lattice of pillars and boxes 1.5 m around it; the
    gaps (free discs of radius < 0.16 m) leave no room for a 0.35 m robot footprint anywhere
    near the target."""
    rng = np.random.default_rng(seed)
    pitch, extent = 0.25, 1.5
    pedestal_h = rng.uniform(0.6, 1.0)
    pedestal = _box((0.3, 0.3, pedestal_h), (0.0, 0.0, pedestal_h / 2), _OBJECT_COLOURS[0])
    pedestal = _with_target(pedestal, "pedestal_top", (0.0, 0.0, pedestal_h))
    obstacles = []
    ticks = pitch * np.arange(-round(extent / pitch), round(extent / pitch) + 1)
    for x in ticks:
        for y in ticks:
            if (x == 0.0 and y == 0.0) or math.hypot(x, y) > extent:  # the pedestal's cell
                continue
            w = rng.uniform(0.08, 0.1) if rng.random() > 0.15 else rng.uniform(0.2, 0.3)
            h = rng.uniform(1.0, 1.6)
            jitter = rng.uniform(-0.02, 0.02, size=2)
            obstacles.append(_box((w, w, h), (x + jitter[0], y + jitter[1], h / 2), _METAL))
    return _finish("dense_clutter", seed, _merge(pedestal, *obstacles), rng)


FAMILIES: dict[str, Callable[[int], ProceduralScene]] = {
    "table_room": table_room,
    "counter_wall": counter_wall,
    "shelf": shelf,
    "fridge": fridge,
    "cluttered_table": cluttered_table,
}
IMPOSSIBLE: dict[str, Callable[[int], ProceduralScene]] = {
    "enclosed_box": enclosed_box,
    "dense_clutter": dense_clutter,
}
SCENES: dict[str, Callable[[int], ProceduralScene]] = {
    **FAMILIES,
    "kitchen": kitchen,
    **IMPOSSIBLE,
}


def generate(name: str, seed: int = 0) -> ProceduralScene:
    """The scene ``name`` (a key of ``SCENES``: the families, ``kitchen`` and the impossible
    ones) for ``seed``; the same seed gives identical points."""
    if name not in SCENES:
        raise ValueError(f"name must be one of {sorted(SCENES)}, got {name!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return SCENES[name](int(seed))
