"""Object and clutter models of the synthetic world, each built from several primitives.

Every object model is built in its own frame: x forward, y left, z up, origin on the ground at the
centre of its footprint, so its 3D box is ``(0, 0, h / 2, l, w, h, 0)`` in that frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.data.synth.mesh import EMISSIVE, FACADE, FOLIAGE, GLASS, SOLID, Mesh, box, cone, cylinder, merge, sphere

TYRE = (0.05, 0.05, 0.05)
GLASS_TINT = (0.08, 0.1, 0.12)
HEADLIGHT = (1.0, 0.95, 0.8)
TAILLIGHT = (0.9, 0.05, 0.03)

CAR_PAINTS = np.array(
    [
        [0.8, 0.8, 0.8], [0.1, 0.1, 0.12], [0.55, 0.05, 0.05], [0.1, 0.2, 0.5], [0.45, 0.45, 0.48],
        [0.9, 0.9, 0.85], [0.15, 0.35, 0.2], [0.7, 0.55, 0.1], [0.3, 0.15, 0.1], [0.2, 0.5, 0.7],
    ]
)  # fmt: skip
CLOTHES = np.array(
    [
        [0.1, 0.1, 0.15], [0.6, 0.1, 0.1], [0.15, 0.25, 0.5], [0.8, 0.8, 0.75], [0.3, 0.35, 0.2],
        [0.85, 0.6, 0.1], [0.4, 0.4, 0.42], [0.5, 0.2, 0.45], [0.2, 0.5, 0.5], [0.25, 0.15, 0.1],
    ]
)  # fmt: skip
SKIN = np.array([[0.95, 0.78, 0.65], [0.8, 0.6, 0.45], [0.55, 0.38, 0.25], [0.35, 0.22, 0.14]])


@dataclass
class ObjectModel:
    """A mesh in its own frame and the size ``(l, w, h)`` metres of the box that encloses it."""

    subtype: str
    mesh: Mesh
    size: tuple[float, float, float]


def _jitter(rng: np.random.Generator, colour, amount: float = 0.05) -> np.ndarray:
    return np.clip(np.asarray(colour) + rng.normal(0, amount, 3), 0, 1)


def _wheels(l: float, w: float, radius: float, axles: list[float]) -> list[Mesh]:
    out = []
    for x in axles:
        for side in (1, -1):
            out.append(cylinder((x, side * (w / 2 - 0.13), radius), radius, 0.24, TYRE, axis="y"))
    return out


def _lights(l: float, w: float, z: float) -> list[Mesh]:
    out = []
    for side in (1, -1):
        out.append(box((l / 2 - 0.02, side * (w / 2 - 0.25), z), (0.05, 0.3, 0.12), HEADLIGHT, EMISSIVE))
        out.append(box((-l / 2 + 0.02, side * (w / 2 - 0.2), z), (0.05, 0.25, 0.12), TAILLIGHT, EMISSIVE))
    return out


def vehicle(subtype: str, rng: np.random.Generator) -> ObjectModel:
    """A car, van, truck or bus with wheels, windows and lights; sizes vary per object."""
    paint = _jitter(rng, CAR_PAINTS[rng.integers(len(CAR_PAINTS))])
    if subtype == "car":
        l, w, h = rng.uniform(3.9, 4.9), rng.uniform(1.7, 1.95), rng.uniform(1.4, 1.65)
        r = 0.32
        body_top = 0.58 * h
        cabin_l = rng.uniform(0.48, 0.58) * l
        parts = [
            box((0, 0, (r * 0.6 + body_top) / 2), (l, w, body_top - r * 0.6), paint),
            box((-0.06 * l, 0, (body_top + h) / 2 - 0.03), (cabin_l, 0.9 * w, h - body_top - 0.06), GLASS_TINT, GLASS),
            box((-0.06 * l, 0, h - 0.03), (cabin_l * 0.92, 0.86 * w, 0.06), paint),
        ]
        parts += _wheels(l, w, r, [l / 2 - 0.8, -l / 2 + 0.8]) + _lights(l, w, body_top - 0.15)
    elif subtype == "van":
        l, w, h = rng.uniform(4.6, 5.6), rng.uniform(1.9, 2.1), rng.uniform(1.9, 2.4)
        r = 0.35
        hood = 0.9
        parts = [
            box((-hood / 2, 0, (r * 0.6 + h) / 2), (l - hood, w, h - r * 0.6), paint),
            box((l / 2 - hood / 2, 0, (r * 0.6 + 0.5 * h) / 2), (hood, w, 0.5 * h - r * 0.6), paint),
            box((l / 2 - hood - 0.01, 0, 0.72 * h), (0.04, 0.92 * w, 0.3 * h), GLASS_TINT, GLASS),
            box((l / 2 - hood - 0.6, 0, 0.72 * h), (0.9, w + 0.02, 0.25 * h), GLASS_TINT, GLASS),
        ]
        parts += _wheels(l, w, r, [l / 2 - 0.9, -l / 2 + 0.9]) + _lights(l, w, 0.42 * h)
    elif subtype == "truck":
        l, w, h = rng.uniform(6.5, 9.5), rng.uniform(2.3, 2.55), rng.uniform(2.9, 3.6)
        r = 0.5
        cab = rng.uniform(1.8, 2.3)
        cargo = _jitter(rng, [0.85, 0.85, 0.82] if rng.random() < 0.6 else CAR_PAINTS[rng.integers(10)])
        parts = [
            box((l / 2 - cab / 2, 0, (0.45 + 0.82 * h) / 2), (cab, w, 0.82 * h - 0.45), paint),
            box((l / 2 - 0.02, 0, 0.62 * h), (0.06, 0.9 * w, 0.22 * h), GLASS_TINT, GLASS),
            box((-cab / 2 - 0.1, 0, (0.9 + h) / 2), (l - cab - 0.2, w, h - 0.9), cargo),
            box((-cab / 2, 0, 0.7), (l - cab, 0.8 * w, 0.3), TYRE),
        ]
        parts += _wheels(l, w, r, [l / 2 - 1.0, -l / 2 + 1.6, -l / 2 + 0.6]) + _lights(l, w, 0.7)
    elif subtype == "bus":
        l, w, h = rng.uniform(10.0, 12.5), rng.uniform(2.45, 2.55), rng.uniform(3.0, 3.35)
        r = 0.5
        parts = [
            box((0, 0, (0.3 + h) / 2), (l, w, h - 0.3), paint),
            box((0, 0, 0.68 * h), (l - 1.2, w + 0.02, 0.3 * h), GLASS_TINT, GLASS),
            box((l / 2 + 0.005, 0, 0.62 * h), (0.02, 0.9 * w, 0.42 * h), GLASS_TINT, GLASS),
        ]
        parts += _wheels(l, w, r, [l / 2 - 2.4, -l / 2 + 2.8]) + _lights(l, w, 0.6)
    else:
        raise ValueError(f"unknown vehicle subtype {subtype!r}")
    return ObjectModel(subtype, merge(parts), (float(l), float(w), float(h)))


def human(rng: np.random.Generator, height: float | None = None, phase: float = 0.0) -> ObjectModel:
    """A person of ``height`` metres (1.5..1.95 when drawn) with legs, torso, arms and head.

    ``phase`` (radians) swings the legs and arms for a walking pose.
    """
    H = float(height if height is not None else rng.uniform(1.5, 1.95))
    top = _jitter(rng, CLOTHES[rng.integers(len(CLOTHES))])
    legs = _jitter(rng, CLOTHES[rng.integers(len(CLOTHES))])
    skin = _jitter(rng, SKIN[rng.integers(len(SKIN))], 0.03)
    head_r = 0.065 * H
    leg_h = 0.47 * H
    torso_h = H - leg_h - 2 * head_r - 0.03
    width = rng.uniform(0.34, 0.42)
    swing = 0.12 * np.sin(phase)
    parts = [
        box((swing, 0.085, leg_h / 2), (0.15, 0.14, leg_h), legs),
        box((-swing, -0.085, leg_h / 2), (0.15, 0.14, leg_h), legs),
        box((0, 0, leg_h + torso_h / 2), (0.24, width, torso_h), top),
        box((-swing * 0.8, width / 2 + 0.05, leg_h + torso_h * 0.55), (0.1, 0.09, torso_h * 0.95), top),
        box((swing * 0.8, -width / 2 - 0.05, leg_h + torso_h * 0.55), (0.1, 0.09, torso_h * 0.95), top),
        sphere((0.0, 0, H - head_r), head_r, skin, squash=1.15),
    ]
    if rng.random() < 0.3:  # a bag or backpack makes silhouettes less uniform
        parts.append(box((-0.17, 0, leg_h + torso_h * 0.6), (0.12, 0.28, 0.35), _jitter(rng, [0.2, 0.2, 0.2])))
    return ObjectModel("pedestrian", merge(parts), (0.5, float(width + 0.2), H))


# --- clutter: everything that is not an object ----------------------------------------------------


def street_light(rng: np.random.Generator, facing: float) -> Mesh:
    """Pole with an arm reaching over the road (``facing`` radians) and a lamp at its end."""
    h = rng.uniform(6.0, 8.0)
    grey = _jitter(rng, [0.35, 0.36, 0.38], 0.03)
    arm = 1.6
    dx, dy = np.cos(facing), np.sin(facing)
    return merge(
        [
            cylinder((0, 0, 0), 0.09, h, grey),
            box((dx * arm / 2, dy * arm / 2, h), (abs(dx) * arm + 0.08, abs(dy) * arm + 0.08, 0.08), grey),
            box((dx * arm, dy * arm, h - 0.1), (0.5, 0.5, 0.12), HEADLIGHT, EMISSIVE),
        ]
    )


def tree(rng: np.random.Generator) -> Mesh:
    trunk_h = rng.uniform(1.8, 3.0)
    crown = rng.uniform(1.3, 2.6)
    green = _jitter(rng, [0.18, 0.38, 0.12], 0.05)
    trunk = cylinder((0, 0, 0), rng.uniform(0.12, 0.25), trunk_h + crown * 0.5, _jitter(rng, [0.3, 0.2, 0.12], 0.03))
    if rng.random() < 0.3:
        top = cone((0, 0, trunk_h), crown, crown * 2.5, green, FOLIAGE)
    else:
        top = sphere((0, 0, trunk_h + crown * 0.8), crown, green, FOLIAGE, rings=5, segments=9, squash=0.9)
    return merge([trunk, top])


def barrier(rng: np.random.Generator, yaw: float) -> Mesh:
    """A concrete or red-and-white road barrier, a low wall a few metres long."""
    length = rng.uniform(2.0, 4.0)
    h = rng.uniform(0.8, 1.1)
    if rng.random() < 0.5:
        return box((0, 0, h / 2), (length, 0.5, h), _jitter(rng, [0.7, 0.7, 0.68], 0.04), yaw=yaw)
    parts = [box((0, 0, h * 0.75), (length, 0.15, h * 0.3), (0.85, 0.1, 0.1), yaw=yaw)]
    for s in (-0.4, 0.4):
        c, si = np.cos(yaw), np.sin(yaw)
        parts.append(box((c * s * length, si * s * length, h * 0.4), (0.1, 0.1, h * 0.8), (0.9, 0.9, 0.9)))
    return merge(parts)


def bin_or_cabinet(rng: np.random.Generator) -> Mesh:
    """Human-sized street furniture (bins, utility cabinets, post boxes): clutter that looks like
    the size of an object."""
    h = rng.uniform(0.9, 1.6)
    colour = _jitter(rng, [[0.15, 0.3, 0.2], [0.4, 0.4, 0.42], [0.7, 0.5, 0.1], [0.2, 0.2, 0.5]][rng.integers(4)])
    return box((0, 0, h / 2), (rng.uniform(0.5, 0.9), rng.uniform(0.5, 0.9), h), colour)


def bollard(rng: np.random.Generator) -> Mesh:
    return cylinder((0, 0, 0), 0.1, rng.uniform(0.8, 1.1), _jitter(rng, [0.25, 0.25, 0.27], 0.03))


def sign(rng: np.random.Generator, facing: float) -> Mesh:
    h = rng.uniform(2.2, 3.0)
    colour = [(0.1, 0.3, 0.7), (0.8, 0.1, 0.1), (0.9, 0.8, 0.1)][rng.integers(3)]
    return merge(
        [
            cylinder((0, 0, 0), 0.04, h, (0.5, 0.5, 0.5)),
            box((0, 0, h), (0.06, 0.7, 0.7), colour, yaw=facing),
        ]
    )


def shelter(rng: np.random.Generator, yaw: float) -> Mesh:
    """Bus-stop shelter: a glass back panel under a roof."""
    length = rng.uniform(3.0, 5.0)
    c, s = np.cos(yaw), np.sin(yaw)
    back = (-s * 0.6, c * 0.6)
    return merge(
        [
            box((0, 0, 2.5), (length, 1.5, 0.1), (0.3, 0.3, 0.32), yaw=yaw),
            box((back[0], back[1], 1.25), (length, 0.05, 2.4), GLASS_TINT, GLASS, yaw=yaw),
        ]
    )


def building(rng: np.random.Generator, x0: float, x1: float, y_near: float, side: int) -> Mesh:
    """A block from ``x0`` to ``x1`` along the road whose facade stands at ``y_near`` on ``side``
    (+1 left, -1 right); its walls carry a procedural window grid (FACADE material)."""
    depth = rng.uniform(8.0, 20.0)
    h = rng.uniform(5.0, 28.0)
    colour = _jitter(
        rng, [[0.6, 0.55, 0.5], [0.7, 0.68, 0.62], [0.45, 0.35, 0.3], [0.5, 0.52, 0.55]][rng.integers(4)], 0.04
    )
    cy = y_near + side * depth / 2
    parts = [box(((x0 + x1) / 2, cy, h / 2), (x1 - x0, depth, h), colour, FACADE)]
    if rng.random() < 0.4:  # a setback storey on top
        h2 = rng.uniform(2.5, 6.0)
        parts.append(
            box(((x0 + x1) / 2, cy + side * 1.5, h + h2 / 2), ((x1 - x0) * 0.8, depth - 3.0, h2), colour * 0.9, FACADE)
        )
    return merge(parts)


__all__ = [
    "FACADE",
    "FOLIAGE",
    "GLASS",
    "SOLID",
    "ObjectModel",
    "barrier",
    "bin_or_cabinet",
    "bollard",
    "building",
    "human",
    "shelter",
    "sign",
    "street_light",
    "tree",
    "vehicle",
]
