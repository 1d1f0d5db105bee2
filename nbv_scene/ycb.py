"""YCB objects built from their published dimensions, as plain triangle meshes.

The objects of the YCB object and model set (Calli et al., 2015) are approximated by boxes,
surfaces of revolution and simple compounds of those (the mug is a cup shell with a handle, the
bowl an open shell, the mustard and bleach bottles a body with a cap). Sizes are the set's
published outer dimensions in metres; detail below about a centimetre (rounded edges, labels,
the mustard bottle's taper) is left out, which is below the cell's 1 cm voxel size.

Every object is given in its own frame: origin at the centre of its footprint on the table
(for the mug and the pitcher: on the body's axis, the handle sticks out), z up, resting on
z = 0. Meshes are ``vertices (V, 3) float64 [m]`` and ``triangles (T, 3)
int64`` with counter-clockwise winding seen from outside (normals point out of the material).

API:
- :class:`Mesh` (``transformed``, ``concatenate``, ``areas``, ``normals``, ``sample_surface``),
- primitives :func:`box`, :func:`lathe`, :func:`cylinder`, :func:`cup`, :func:`sphere`,
- :data:`YCB_OBJECTS` (name -> :class:`YcbObject`) and :func:`ycb_object`.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Callable, Sequence

import numpy as np


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh: ``vertices (V, 3) float64 [m]``, ``triangles (T, 3) int64``."""

    vertices: np.ndarray
    triangles: np.ndarray

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=np.float64)
        t = np.ascontiguousarray(self.triangles, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f'vertices must be (V, 3), got shape {v.shape}')
        if t.ndim != 2 or t.shape[1] != 3:
            raise ValueError(f'triangles must be (T, 3), got shape {t.shape}')
        if t.size and (t.min() < 0 or t.max() >= len(v)):
            raise ValueError(f'triangle indices must lie in [0, {len(v)}), '
                             f'got [{t.min()}, {t.max()}]')
        object.__setattr__(self, 'vertices', v)
        object.__setattr__(self, 'triangles', t)

    def transformed(self, T: np.ndarray) -> 'Mesh':
        """This mesh with its vertices mapped by the (4, 4) transform ``T``."""
        T = np.asarray(T, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f'T must be (4, 4), got shape {T.shape}')
        return Mesh(self.vertices @ T[:3, :3].T + T[:3, 3], self.triangles)

    def translated(self, offset) -> 'Mesh':
        return Mesh(self.vertices + np.asarray(offset, dtype=np.float64), self.triangles)

    @staticmethod
    def concatenate(meshes: Sequence['Mesh']) -> 'Mesh':
        """One mesh holding all of ``meshes`` (not merged: shared surfaces stay doubled)."""
        if not meshes:
            return Mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        return Mesh(np.concatenate([m.vertices for m in meshes]),
                    np.concatenate([m.triangles + o for m, o in zip(meshes, offsets)]))

    def _edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        return a, b - a, c - a

    def areas(self) -> np.ndarray:
        """(T,) float64 triangle areas [m^2]."""
        _, e1, e2 = self._edges()
        return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)

    def normals(self) -> np.ndarray:
        """(T,) x 3 float64 unit outward normals (zero for degenerate triangles)."""
        _, e1, e2 = self._edges()
        n = np.cross(e1, e2)
        length = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, length, out=np.zeros_like(n), where=length > 0)

    def signed_volume(self) -> float:
        """Enclosed volume [m^3], positive for a closed mesh with outward normals."""
        a, e1, e2 = self._edges()
        return float(np.einsum('ij,ij->i', a, np.cross(a + e1, a + e2)).sum() / 6.0)

    def sample_surface(self, spacing: float, rng: np.random.Generator,
                       mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Points spread uniformly over the surface, about one per ``spacing``^2 of area.

        ``mask`` (T,) bool limits sampling to some triangles. Returns ``points (N, 3)
        float64 [m]`` and the index ``(N,) int64`` of the triangle each lies on.
        """
        if not spacing > 0:
            raise ValueError(f'spacing must be positive, got {spacing!r}')
        areas = self.areas()
        if mask is not None:
            areas = np.where(np.asarray(mask, dtype=bool), areas, 0.0)
        total = float(areas.sum())
        count = int(round(total / spacing ** 2))
        if count == 0:
            return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
        tri = rng.choice(len(areas), size=count, p=areas / total)
        r1, r2 = rng.random(count), rng.random(count)
        # Folding the unit square onto the triangle keeps the density uniform.
        flip = r1 + r2 > 1.0
        r1[flip], r2[flip] = 1.0 - r1[flip], 1.0 - r2[flip]
        a, e1, e2 = (x[tri] for x in self._edges())
        return a + r1[:, None] * e1 + r2[:, None] * e2, tri


def box(sx: float, sy: float, sz: float) -> Mesh:
    """A closed box of edge lengths (sx, sy, sz) [m], centred in x and y, standing on z = 0."""
    if min(sx, sy, sz) <= 0:
        raise ValueError(f'box edges must be positive, got {sx}, {sy}, {sz}')
    x, y = sx / 2.0, sy / 2.0
    v = np.array([[-x, -y, 0], [x, -y, 0], [x, y, 0], [-x, y, 0],
                  [-x, -y, sz], [x, -y, sz], [x, y, sz], [-x, y, sz]], dtype=np.float64)
    t = np.array([[0, 2, 1], [0, 3, 2],      # bottom (normal -z)
                  [4, 5, 6], [4, 6, 7],      # top
                  [0, 1, 5], [0, 5, 4],      # -y
                  [1, 2, 6], [1, 6, 5],      # +x
                  [2, 3, 7], [2, 7, 6],      # +y
                  [3, 0, 4], [3, 4, 7]])     # -x
    return Mesh(v, t)


def lathe(profile: Sequence[tuple[float, float]], segments: int = 32) -> Mesh:
    """The surface swept by rotating a (radius, z) polyline [m] about the z axis.

    Walk the profile with the material on the left when seen with the radius axis pointing
    right and z up (e.g. from the axis out along the bottom, up the outside, back down the
    inside): the normals then point out of the material. Profile points with radius 0 lie on
    the axis and close the surface there.
    """
    prof = np.asarray(profile, dtype=np.float64)
    if prof.ndim != 2 or prof.shape[1] != 2 or len(prof) < 2:
        raise ValueError(f'profile must be (n >= 2, 2) (radius, z) pairs, got {prof.shape}')
    if np.any(prof[:, 0] < 0):
        raise ValueError('profile radii must be >= 0')
    if segments < 3:
        raise ValueError(f'segments must be >= 3, got {segments}')
    theta = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    c, s = np.cos(theta), np.sin(theta)
    verts: list[np.ndarray] = []
    rings: list[np.ndarray | int] = []
    for r, z in prof:
        start = sum(len(x) for x in verts)
        if r == 0.0:
            verts.append(np.array([[0.0, 0.0, z]]))
            rings.append(start)
        else:
            verts.append(np.stack([r * c, r * s, np.full(segments, z)], axis=1))
            rings.append(np.arange(start, start + segments))
    tris = []
    nxt = np.roll(np.arange(segments), -1)
    for a, b in zip(rings[:-1], rings[1:]):
        if isinstance(a, int) and isinstance(b, int):
            continue
        if isinstance(a, int):
            tris.append(np.stack([np.full(segments, a), b[nxt], b], axis=1))
        elif isinstance(b, int):
            tris.append(np.stack([a, a[nxt], np.full(segments, b)], axis=1))
        else:
            tris.append(np.stack([a, b[nxt], b], axis=1))
            tris.append(np.stack([a, a[nxt], b[nxt]], axis=1))
    return Mesh(np.concatenate(verts), np.concatenate(tris))


def cylinder(radius: float, height: float, segments: int = 32) -> Mesh:
    """A closed cylinder standing on z = 0 [m]."""
    return lathe([(0.0, 0.0), (radius, 0.0), (radius, height), (0.0, height)], segments)


def cup(radius: float, height: float, wall: float, base: float, segments: int = 32) -> Mesh:
    """An open-topped cylindrical shell: outer radius, height, wall and base thickness [m]."""
    if not 0 < wall < radius or not 0 < base < height:
        raise ValueError(f'cup needs 0 < wall < radius and 0 < base < height, got wall={wall}, '
                         f'radius={radius}, base={base}, height={height}')
    inner = radius - wall
    return lathe([(0.0, 0.0), (radius, 0.0), (radius, height), (inner, height), (inner, base),
                  (0.0, base)], segments)


def sphere(radius: float, segments: int = 24) -> Mesh:
    """A sphere resting on z = 0 (centre at z = radius) [m]."""
    phi = np.linspace(-math.pi / 2, math.pi / 2, segments // 2 + 1)
    return lathe([(max(0.0, radius * math.cos(p)) if abs(p) < math.pi / 2 - 1e-9 else 0.0,
                   radius + radius * math.sin(p)) for p in phi], segments)


@dataclass(frozen=True)
class YcbObject:
    """One object of the YCB set: its id, name, published size and how to build its mesh.

    ``size`` is the published outer (x, y, z) extent [m] of the object standing upright.
    """

    ycb_id: str
    name: str
    size: tuple[float, float, float]
    build: Callable[[], Mesh]

    def mesh(self) -> Mesh:
        """The object's mesh in its own frame (footprint centred at the origin, on z = 0)."""
        return self.build()


def _box_object(ycb_id: str, name: str, x: float, y: float, z: float) -> YcbObject:
    return YcbObject(ycb_id, name, (x, y, z), lambda: box(x, y, z))


def _can(ycb_id: str, name: str, diameter: float, height: float) -> YcbObject:
    return YcbObject(ycb_id, name, (diameter, diameter, height),
                     lambda: cylinder(diameter / 2.0, height))


def _mug() -> Mesh:
    # Body 80 mm across, 82 mm high, 4 mm walls; a 3-bar handle 28 mm out on +x.
    r, h = 0.040, 0.082
    body = cup(r, h, 0.004, 0.006)
    bar = 0.010
    out = r + 0.028
    handle = [
        box(out - r + 0.002, bar, bar).translated((r + (out - r) / 2 - 0.001, 0.0, 0.015)),
        box(out - r + 0.002, bar, bar).translated((r + (out - r) / 2 - 0.001, 0.0, 0.060)),
        box(bar, bar, 0.055).translated((out - bar / 2, 0.0, 0.015)),
    ]
    return Mesh.concatenate([body, *handle])


def _bowl() -> Mesh:
    # 159 mm across the rim, 53 mm high, an 80 mm foot, 4 mm walls: an open conical shell.
    rt, rb, h, w = 0.0795, 0.040, 0.053, 0.004
    return lathe([(0.0, 0.0), (rb, 0.0), (rt, h), (rt - w, h), (rb - w, w), (0.0, w)], 40)


def _mustard() -> Mesh:
    # 50 x 85 mm body, 175 mm to the tip of the cap.
    body = box(0.050, 0.085, 0.140)
    shoulder = cylinder(0.020, 0.015).translated((0.0, 0.0, 0.140))
    cap = cylinder(0.012, 0.020).translated((0.0, 0.0, 0.155))
    return Mesh.concatenate([body, shoulder, cap])


def _bleach() -> Mesh:
    # 65 x 98 mm body, 250 mm to the top of the cap, which sits towards one side.
    body = box(0.065, 0.098, 0.200)
    neck = cylinder(0.022, 0.025).translated((0.0, 0.020, 0.200))
    cap = cylinder(0.016, 0.025).translated((0.0, 0.020, 0.225))
    return Mesh.concatenate([body, neck, cap])


def _pitcher() -> Mesh:
    # 108 mm across (body), 235 mm high, with a box handle 40 mm out on -x.
    body = lathe([(0.0, 0.0), (0.054, 0.0), (0.054, 0.200), (0.045, 0.235), (0.041, 0.235),
                  (0.050, 0.200), (0.050, 0.006), (0.0, 0.006)], 36)
    handle = [box(0.042, 0.014, 0.014).translated((-0.074, 0.0, 0.190)),
              box(0.042, 0.014, 0.014).translated((-0.074, 0.0, 0.040)),
              box(0.014, 0.014, 0.164).translated((-0.088, 0.0, 0.040))]
    return Mesh.concatenate([body, *handle])


YCB_OBJECTS: dict[str, YcbObject] = {o.name: o for o in (
    _can('002', 'master_chef_can', 0.102, 0.139),
    _box_object('003', 'cracker_box', 0.060, 0.158, 0.210),
    _box_object('004', 'sugar_box', 0.038, 0.089, 0.175),
    _can('005', 'tomato_soup_can', 0.066, 0.101),
    YcbObject('006', 'mustard_bottle', (0.050, 0.085, 0.175), _mustard),
    _can('007', 'tuna_fish_can', 0.085, 0.033),
    _box_object('008', 'pudding_box', 0.035, 0.110, 0.089),
    _box_object('009', 'gelatin_box', 0.028, 0.085, 0.073),
    _box_object('010', 'potted_meat_can', 0.050, 0.097, 0.082),
    YcbObject('013', 'apple', (0.075, 0.075, 0.075), lambda: sphere(0.0375)),
    YcbObject('017', 'orange', (0.073, 0.073, 0.073), lambda: sphere(0.0365)),
    YcbObject('019', 'pitcher_base', (0.190, 0.108, 0.235), _pitcher),
    YcbObject('021', 'bleach_cleanser', (0.065, 0.098, 0.250), _bleach),
    YcbObject('024', 'bowl', (0.159, 0.159, 0.053), _bowl),
    YcbObject('025', 'mug', (0.108, 0.080, 0.082), _mug),
    _box_object('036', 'wood_block', 0.085, 0.085, 0.200),
    _box_object('061', 'foam_brick', 0.050, 0.075, 0.050),
    _box_object('077', 'rubiks_cube', 0.057, 0.057, 0.057),
)}


def ycb_object(name: str) -> YcbObject:
    """The object named ``name`` (e.g. ``'cracker_box'``); KeyError lists the known names."""
    try:
        return YCB_OBJECTS[name]
    except KeyError:
        raise KeyError(f"unknown YCB object '{name}'; known: {', '.join(sorted(YCB_OBJECTS))}"
                       ) from None
