"""Object catalog of the configurable non-rigid objects (DESIGN.md section 5).

75 aligned objects = 5 prismatic shapes x 3 heights x 5 visual textures. In the
aligned set the intrinsic properties follow the extrinsic ones:

  stiffness by shape    cylinder 3, ellipsoid 9, cube 15, cuboid 20, hexagonal prism 25 kPa
  mass by height        0.12 m -> 0.3 kg, 0.15 m -> 0.5 kg, 0.175 m -> 0.7 kg
  friction by texture   t0 0.1, t1 0.15, t2 0.35, t3 0.47, t4 0.8
  brightness by texture t0 1.0 (white), t1 0.78, t2 0.59, t3 0.39, t4 0.0 (black)

Six surprise objects (index 75..80) break one of these links each.

Decorrelated objects (`random_objects(n, seed)`, ids ``random<seed>_<i>``) take shape, height and
texture from the catalogue but draw stiffness, mass and friction independently and uniformly
within the aligned ranges: inner weights, foam and skin are exchangeable, so the look says
nothing about the physics. Object i of a seed is the same whatever n is.

Geometry (outer surface incl. the 15 mm foam cover; object frame at the centre,
z up, the grasp axis is object y):

  cylinder         radius 0.035 m
  ellipsoid        spheroid, semi-axes 0.040 x 0.040 x height/2
  cube             square cross-section, half-widths 0.032 x 0.032 m
  cuboid           rectangular cross-section, half-widths 0.042 (x) x 0.028 (y) m
  hexagonal_prism  circumradius 0.036 m, flats facing +-y (apothem 0.0312 m)

`ObjectSpec.half_extents()` gives (a1, a2, a3) of the bounding box, and
`ObjectSpec.grasp_half_width()` the half-width along the grasp axis (object y).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

SHAPES: tuple[str, ...] = ("cylinder", "ellipsoid", "cube", "cuboid", "hexagonal_prism")
HEIGHTS: tuple[float, ...] = (0.12, 0.15, 0.175)
STIFFNESS_BY_SHAPE: tuple[float, ...] = (3e3, 9e3, 15e3, 20e3, 25e3)
MASS_BY_HEIGHT: tuple[float, ...] = (0.3, 0.5, 0.7)
FRICTION_BY_TEXTURE: tuple[float, ...] = (0.1, 0.15, 0.35, 0.47, 0.8)
BRIGHTNESS_BY_TEXTURE: tuple[float, ...] = (1.0, 0.78, 0.59, 0.39, 0.0)
NUM_TEXTURES = 5

PROPERTY_NAMES: tuple[str, ...] = ("shape", "size", "visual_texture", "stiffness", "mass", "friction")
PROPERTY_UNITS: tuple[str, ...] = ("class", "m", "1", "Pa", "kg", "1")

FOAM_THICKNESS = 0.015  # m, polyurethane cover over the rigid inner block

# Cross-section half-widths (m) of the outer surface, see module docstring.
CYLINDER_RADIUS = 0.035
ELLIPSOID_SEMI_AXIS = 0.040
CUBE_HALF_WIDTH = 0.032
CUBOID_HALF_WIDTHS = (0.042, 0.028)
HEX_CIRCUMRADIUS = 0.036


@dataclass(frozen=True)
class ObjectSpec:
    object_id: str
    index: int
    shape: str
    height: float
    texture: int
    brightness: float
    stiffness: float
    mass: float
    friction: float
    surprise: bool

    @property
    def shape_index(self) -> int:
        return SHAPES.index(self.shape)

    def properties(self) -> dict[str, float]:
        """Ground-truth properties in PROPERTY_NAMES order and PROPERTY_UNITS units."""
        return {
            "shape": float(self.shape_index),
            "size": float(self.height),
            "visual_texture": float(self.brightness),
            "stiffness": float(self.stiffness),
            "mass": float(self.mass),
            "friction": float(self.friction),
        }

    def half_extents(self) -> tuple[float, float, float]:
        """Bounding-box half-extents (a1, a2, a3) of the outer surface in the object frame (m)."""
        a3 = self.height / 2.0
        if self.shape == "cylinder":
            return (CYLINDER_RADIUS, CYLINDER_RADIUS, a3)
        if self.shape == "ellipsoid":
            return (ELLIPSOID_SEMI_AXIS, ELLIPSOID_SEMI_AXIS, a3)
        if self.shape == "cube":
            return (CUBE_HALF_WIDTH, CUBE_HALF_WIDTH, a3)
        if self.shape == "cuboid":
            return (CUBOID_HALF_WIDTHS[0], CUBOID_HALF_WIDTHS[1], a3)
        if self.shape == "hexagonal_prism":
            return (HEX_CIRCUMRADIUS, HEX_CIRCUMRADIUS * math.sqrt(3) / 2, a3)
        raise ValueError(self.shape)

    def grasp_half_width(self) -> float:
        """Half-width of the outer surface along the grasp axis (object y) at mid height (m)."""
        return self.half_extents()[1]

    def contact_radii(self) -> tuple[float, float]:
        """Radii of curvature (m) of the surface at the grasp contact: (horizontal, vertical).

        inf means flat in that direction. The horizontal direction is the sensor x
        axis, the vertical one the sensor y axis (see episode.py).
        """
        if self.shape == "cylinder":
            return (CYLINDER_RADIUS, math.inf)
        if self.shape == "ellipsoid":
            a, c = ELLIPSOID_SEMI_AXIS, self.height / 2.0
            return (a, c * c / a)
        return (math.inf, math.inf)


def _aligned() -> list[ObjectSpec]:
    out = []
    for s, shape in enumerate(SHAPES):
        for h, height in enumerate(HEIGHTS):
            for t in range(NUM_TEXTURES):
                out.append(ObjectSpec(
                    object_id=f"{shape}_h{round(height * 1000)}_t{t}",
                    index=len(out), shape=shape, height=height, texture=t,
                    brightness=BRIGHTNESS_BY_TEXTURE[t], stiffness=STIFFNESS_BY_SHAPE[s],
                    mass=MASS_BY_HEIGHT[h], friction=FRICTION_BY_TEXTURE[t], surprise=False))
    return out


def _surprise() -> list[ObjectSpec]:
    # (shape, height, texture, brightness, stiffness, mass, friction): each breaks one link.
    rows = [
        ("cylinder", 0.15, 2, 0.59, 25e3, 0.5, 0.35),          # stiffer cylinder
        ("hexagonal_prism", 0.15, 2, 0.59, 3e3, 0.5, 0.35),    # softer hexagonal prism
        ("cube", 0.15, 4, 0.0, 15e3, 0.5, 0.1),                # low-friction black object
        ("cuboid", 0.15, 0, 1.0, 20e3, 0.5, 0.8),              # high-friction white object
        ("ellipsoid", 0.12, 2, 0.59, 9e3, 0.7, 0.35),          # short object, heavier ...
        ("cylinder", 0.175, 3, 0.39, 3e3, 0.3, 0.47),          # ... than this tall one
    ]
    return [ObjectSpec(object_id=f"surprise_{i}", index=75 + i, shape=sh, height=h, texture=t,
                       brightness=b, stiffness=k, mass=m, friction=mu, surprise=True)
            for i, (sh, h, t, b, k, m, mu) in enumerate(rows)]


_ALIGNED = tuple(_aligned())
_SURPRISE = tuple(_surprise())
_BY_ID = {o.object_id: o for o in _ALIGNED + _SURPRISE}


def aligned_objects() -> list[ObjectSpec]:
    return list(_ALIGNED)


def surprise_objects() -> list[ObjectSpec]:
    return list(_SURPRISE)


def all_objects() -> list[ObjectSpec]:
    return list(_ALIGNED + _SURPRISE)


FIRST_RANDOM_INDEX = 81   # object indices of decorrelated objects start after the catalogue
_RANDOM_ID = re.compile(r"random(\d+)_(\d+)")


def random_object(seed: int, i: int) -> ObjectSpec:
    """Decorrelated object i of `seed` (see module doc): catalogue look, independent physics."""
    if seed < 0 or i < 0:
        raise ValueError(f"random object needs seed >= 0 and i >= 0, got seed {seed}, i {i}")
    rng = np.random.default_rng([0xDEC0, int(seed), int(i)])
    s, h, t = int(rng.integers(len(SHAPES))), int(rng.integers(len(HEIGHTS))), int(rng.integers(NUM_TEXTURES))
    k = float(rng.uniform(min(STIFFNESS_BY_SHAPE), max(STIFFNESS_BY_SHAPE)))
    m = float(rng.uniform(min(MASS_BY_HEIGHT), max(MASS_BY_HEIGHT)))
    mu = float(rng.uniform(min(FRICTION_BY_TEXTURE), max(FRICTION_BY_TEXTURE)))
    return ObjectSpec(object_id=f"random{seed}_{i}", index=FIRST_RANDOM_INDEX + i, shape=SHAPES[s],
                      height=HEIGHTS[h], texture=t, brightness=BRIGHTNESS_BY_TEXTURE[t], stiffness=round(k, 1),
                      mass=round(m, 4), friction=round(mu, 4), surprise=False)


def random_objects(n: int, seed: int) -> list[ObjectSpec]:
    """The first `n` decorrelated objects of `seed`."""
    return [random_object(seed, i) for i in range(int(n))]


def get_object(object_id: str) -> ObjectSpec:
    """Catalogue, surprise or decorrelated (``random<seed>_<i>``) object by id."""
    if (m := _RANDOM_ID.fullmatch(object_id)) is not None:
        return random_object(int(m.group(1)), int(m.group(2)))
    try:
        return _BY_ID[object_id]
    except KeyError:
        raise ValueError(f"unknown object id {object_id!r}; valid ids: {', '.join(_BY_ID)}, "
                         f"or random<seed>_<i> for a decorrelated object") from None


def _ranges() -> dict[str, tuple[float, float]]:
    out = {}
    for name in PROPERTY_NAMES:
        vals = [o.properties()[name] for o in _ALIGNED]
        out[name] = (min(vals), max(vals))
    return out


PROPERTY_RANGES: dict[str, tuple[float, float]] = _ranges()
