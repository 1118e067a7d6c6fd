"""The layout of one synthetic log: a street with lanes, parking, sidewalks and cross streets;
buildings and street furniture; vehicles and people that move smoothly; the ego trajectory; and the
lighting. Everything is drawn from one seed.

World frame: x along the main street, y to its left, z up, ground at z = 0. Traffic keeps right:
lanes heading +x lie at y < 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from model.classes import SUBTYPE_CLASS
from model.data.synth import assets
from model.data.synth.mesh import Mesh, merge
from model.geometry import make_transform, rotation_z, wrap_yaw

LANE_WIDTH = 3.5
PARKING_WIDTH = 2.4
FRAME_INTERVAL = 0.5  # seconds between frames (2 Hz, like the key frames of driving datasets)
STRIDE = 1.4  # metres per walking cycle of a person
WALK_POSES = 8  # walking poses per cycle (meshes are built once per pose)


@dataclass(frozen=True)
class Lighting:
    """How a log is lit. Colours are linear RGB; ``sun`` is a unit vector towards the sun."""

    name: str
    sun: np.ndarray
    sun_rgb: np.ndarray
    ambient_rgb: np.ndarray
    sky_top: np.ndarray
    sky_horizon: np.ndarray
    exposure: float
    noise_sigma: float  # sensor noise, in 8-bit grey levels
    lamps_on: bool


def draw_lighting(rng: np.random.Generator) -> Lighting:
    """Day (50 %), dusk (30 %) or night-like (20 %), with random sun direction and exposure."""
    kind = rng.choice(["day", "dusk", "night"], p=[0.5, 0.3, 0.2])
    azimuth = rng.uniform(-np.pi, np.pi)
    if kind == "day":
        elev = rng.uniform(0.5, 1.2)
        sun_rgb, ambient = np.array([1.0, 0.97, 0.9]), np.array([0.42, 0.45, 0.5])
        top, horizon = np.array([0.25, 0.45, 0.85]), np.array([0.7, 0.8, 0.92])
        exposure, noise = rng.uniform(0.9, 1.15), rng.uniform(1.5, 3.5)
    elif kind == "dusk":
        elev = rng.uniform(0.05, 0.25)
        sun_rgb, ambient = np.array([1.0, 0.6, 0.3]), np.array([0.25, 0.22, 0.3])
        top, horizon = np.array([0.2, 0.2, 0.45]), np.array([0.95, 0.55, 0.3])
        exposure, noise = rng.uniform(1.1, 1.4), rng.uniform(3.0, 5.0)
    else:
        elev = rng.uniform(0.3, 0.9)  # moonlight
        sun_rgb, ambient = np.array([0.12, 0.14, 0.2]), np.array([0.05, 0.055, 0.08])
        top, horizon = np.array([0.01, 0.015, 0.04]), np.array([0.06, 0.06, 0.09])
        exposure, noise = rng.uniform(1.3, 1.7), rng.uniform(5.0, 8.0)
    sun = np.array([np.cos(elev) * np.cos(azimuth), np.cos(elev) * np.sin(azimuth), np.sin(elev)])
    return Lighting(str(kind), sun, sun_rgb, ambient, top, horizon, float(exposure), float(noise), kind != "day")


@dataclass(frozen=True)
class StreetLayout:
    """Where the road, parking strips, sidewalks and cross streets lie (world frame, metres)."""

    lanes_per_direction: int
    parking: bool
    sidewalk: float
    cross_streets: tuple[tuple[float, float], ...]  # (x centre, width)
    x_min: float
    x_max: float

    @property
    def road_half(self) -> float:
        """Distance from the street's centre line to the kerb."""
        return self.lanes_per_direction * LANE_WIDTH + (PARKING_WIDTH if self.parking else 0.0)

    def lane_center(self, direction: int, k: int) -> float:
        """y of lane ``k`` (0 = next to the centre line) heading ``direction`` (+1 = +x)."""
        return -direction * (k + 0.5) * LANE_WIDTH

    def in_cross_street(self, x: float, margin: float = 0.0) -> bool:
        return any(abs(x - c) < w / 2 + margin for c, w in self.cross_streets)


@dataclass
class Motion:
    """A smooth world-frame trajectory: constant velocity along a heading, with an optional sway
    across it. ``pose(t)`` gives ``(x, y, yaw)``."""

    x0: float
    y0: float
    heading: float
    speed: float
    sway: float = 0.0
    sway_freq: float = 0.0
    sway_phase: float = 0.0
    facing: float | None = None  # yaw when standing still

    def pose(self, t: float) -> tuple[float, float, float]:
        c, s = np.cos(self.heading), np.sin(self.heading)
        along = self.speed * t
        across = self.sway * np.sin(self.sway_freq * t + self.sway_phase)
        x = self.x0 + c * along - s * across
        y = self.y0 + s * along + c * across
        if self.speed == 0.0:
            return x, y, float(wrap_yaw(self.facing if self.facing is not None else self.heading))
        d_across = self.sway * self.sway_freq * np.cos(self.sway_freq * t + self.sway_phase)
        return x, y, float(wrap_yaw(self.heading + np.arctan2(d_across, self.speed)))


@dataclass
class Agent:
    """An object with a track id (>= 1): a vehicle or a person, and how it moves."""

    track_id: int
    subtype: str
    motion: Motion
    model: assets.ObjectModel
    appearance_seed: int  # people are rebuilt per walking pose from this seed
    _poses: dict[int, Mesh] = field(default_factory=dict, repr=False)
    _mesh: Mesh | None = field(default=None, repr=False)

    @property
    def class_id(self) -> int:
        return SUBTYPE_CLASS[self.subtype]

    def mesh_at(self, t: float) -> Mesh:
        """The agent's mesh in its own frame at time ``t``, instance ids set to its track id."""
        mesh = self.model.mesh
        if self.subtype == "pedestrian" and self.motion.speed > 0:
            cycle = self.motion.speed * t / STRIDE + (self.appearance_seed % 7) / 7
            step = int(round(cycle * WALK_POSES)) % WALK_POSES
            if step not in self._poses:
                rng = np.random.default_rng(self.appearance_seed)
                pose = assets.human(rng, self.model.size[2], 2 * np.pi * step / WALK_POSES).mesh
                self._poses[step] = pose.with_instance(self.track_id)
            return self._poses[step]
        if self._mesh is None:
            self._mesh = mesh.with_instance(self.track_id)
        return self._mesh

    def box_at(self, t: float) -> np.ndarray:
        """World-frame 3D box ``[7]`` (x, y, z, l, w, h, yaw) at time ``t``."""
        x, y, yaw = self.motion.pose(t)
        l, w, h = self.model.size
        return np.array([x, y, h / 2, l, w, h, yaw])


@dataclass
class World:
    """Everything in one log: layout, static scenery, agents, ego motion and lighting."""

    seed: int
    layout: StreetLayout
    lighting: Lighting
    static: Mesh
    lamps: np.ndarray  # [L, 3] world positions of street lamps (light sources at night)
    agents: list[Agent]
    ego: Motion
    num_frames: int
    clutter_counts: dict[str, int] = field(default_factory=dict)

    def time(self, frame: int) -> float:
        return frame * FRAME_INTERVAL

    def T_world_ego(self, t: float) -> np.ndarray:
        x, y, yaw = self.ego.pose(t)
        return make_transform(rotation_z(yaw), np.array([x, y, 0.0]))


# --- drawing a world from a seed ------------------------------------------------------------------


def _draw_layout(rng: np.random.Generator, ego_travel: float) -> StreetLayout:
    x_min, x_max = -130.0, ego_travel + 130.0
    crosses = []
    x = rng.uniform(-60, 40)
    while x < x_max - 20:
        crosses.append((float(x), float(rng.uniform(9.0, 13.0))))
        x += rng.uniform(70, 150)
    return StreetLayout(
        lanes_per_direction=int(rng.choice([1, 2], p=[0.4, 0.6])),
        parking=bool(rng.random() < 0.75),
        sidewalk=float(rng.uniform(2.5, 4.5)),
        cross_streets=tuple(crosses),
        x_min=x_min,
        x_max=x_max,
    )


def _draw_scenery(rng: np.random.Generator, lay: StreetLayout) -> tuple[Mesh, np.ndarray, dict[str, int]]:
    parts: list[Mesh] = []
    counts = {k: 0 for k in ("building", "street_light", "tree", "barrier", "furniture", "bollard", "sign", "shelter")}
    kerb = lay.road_half
    lamps = []
    for side in (1, -1):
        # Buildings behind the sidewalk, with alleys between them, none in a cross street.
        x = lay.x_min
        while x < lay.x_max:
            width = rng.uniform(8, 30)
            x0, x1 = x, x + width
            if not any(lay.in_cross_street(v, margin=lay.sidewalk + 1) for v in (x0, (x0 + x1) / 2, x1)):
                y_near = side * (kerb + lay.sidewalk + rng.uniform(0.3, 5.0))
                parts.append(assets.building(rng, x0, x1, y_near, side))
                counts["building"] += 1
            x = x1 + (rng.uniform(0.5, 8.0) if rng.random() < 0.5 else 0.2)
        # Street lights along the kerb, arms over the road.
        x = lay.x_min + rng.uniform(0, 20)
        while x < lay.x_max:
            if not lay.in_cross_street(x, 1.0):
                y = side * (kerb + 0.4)
                parts.append(assets.street_light(rng, facing=np.pi / 2 * (-side)).placed(x, y, 0.0))
                lamps.append([x, y - side * 1.6, 6.5])
                counts["street_light"] += 1
            x += rng.uniform(22, 34)
        # Trees, furniture, bollards and signs on the sidewalk.
        x = lay.x_min
        while x < lay.x_max:
            x += rng.uniform(4, 14)
            if lay.in_cross_street(x, 1.0):
                continue
            r = rng.random()
            y_out = side * (kerb + lay.sidewalk - rng.uniform(0.4, 1.0))
            y_in = side * (kerb + rng.uniform(0.3, 0.8))
            if r < 0.35:
                parts.append(assets.tree(rng).placed(x, y_out, 0.0))
                counts["tree"] += 1
            elif r < 0.55:
                parts.append(assets.bin_or_cabinet(rng).placed(x, y_out, rng.uniform(-np.pi, np.pi)))
                counts["furniture"] += 1
            elif r < 0.65:
                for k in range(rng.integers(2, 5)):
                    parts.append(assets.bollard(rng).placed(x + 1.2 * k, y_in, 0.0))
                    counts["bollard"] += 1
            elif r < 0.72:
                parts.append(assets.sign(rng, 0.0).placed(x, y_in, 0.0))
                counts["sign"] += 1
            elif r < 0.76:
                parts.append(assets.shelter(rng, 0.0 if side > 0 else np.pi).placed(x, y_out - side * 0.5, 0.0))
                counts["shelter"] += 1
    # Construction barriers: in parking strips and at the mouths of cross streets.
    for _ in range(rng.integers(2, 7)):
        x = rng.uniform(lay.x_min, lay.x_max)
        side = rng.choice([1, -1])
        y = side * (kerb - (PARKING_WIDTH / 2 if lay.parking else 0.4))
        for k in range(rng.integers(1, 4)):
            parts.append(assets.barrier(rng, 0.0).placed(x + 3.5 * k, y, 0.0))
            counts["barrier"] += 1
    for xc, _ in lay.cross_streets:
        if rng.random() < 0.5:
            side = rng.choice([1, -1])
            y = side * (kerb + lay.sidewalk + rng.uniform(8, 25))
            parts.append(assets.barrier(rng, np.pi / 2).placed(xc + rng.uniform(-2, 2), y, 0.0))
            counts["barrier"] += 1
    return merge(parts), np.array(lamps, np.float64).reshape(-1, 3), counts


def _draw_agents(rng: np.random.Generator, lay: StreetLayout, ego: Motion, duration: float) -> list[Agent]:
    agents: list[Agent] = []
    traffic = rng.uniform(0.6, 1.4)
    crowd = rng.uniform(0.6, 1.6)

    def add(subtype: str, motion: Motion, model: assets.ObjectModel | None = None, seed: int = 0) -> None:
        seed = seed or int(rng.integers(1, 2**31))
        if model is None:
            sub_rng = np.random.default_rng(seed)
            model = assets.human(sub_rng) if subtype == "pedestrian" else assets.vehicle(subtype, sub_rng)
        agents.append(Agent(len(agents) + 1, subtype, motion, model, seed))

    def vehicle_subtype() -> str:
        return str(rng.choice(["car", "van", "truck", "bus"], p=[0.68, 0.17, 0.1, 0.05]))

    # Moving traffic, lane by lane; one speed per lane keeps gaps constant (no collisions).
    ego_lane_y = ego.y0
    for direction in (1, -1):
        for k in range(lay.lanes_per_direction):
            y = lay.lane_center(direction, k)
            is_ego_lane = direction == 1 and abs(y - ego_lane_y) < 0.1
            # Other lanes go at least 2 m/s faster or slower, so nobody rides beside the ego for
            # a whole log and hides a side camera.
            speed = ego.speed if is_ego_lane else max(1.0, ego.speed + rng.choice([-1, 1]) * rng.uniform(2, 4))
            span_lo = lay.x_min - (speed * duration if direction == 1 else 0)
            span_hi = lay.x_max + (speed * duration if direction == -1 else 0)
            x = span_lo + rng.uniform(0, 20)
            while x < span_hi:
                sub = vehicle_subtype()
                seed = int(rng.integers(1, 2**31))
                model = assets.vehicle(sub, np.random.default_rng(seed))
                length = model.size[0]
                if not (is_ego_lane and abs(x) < 12 + length / 2):
                    sway = rng.uniform(0, 0.25)
                    add(
                        sub,
                        Motion(
                            x,
                            y,
                            0.0 if direction == 1 else np.pi,
                            speed,
                            sway,
                            rng.uniform(0.1, 0.3),
                            rng.uniform(0, 6),
                        ),
                        model,
                        seed,
                    )
                x += length + rng.uniform(9, 45) / traffic
    # Parked vehicles along both kerbs.
    if lay.parking:
        for side in (1, -1):
            x = lay.x_min
            while x < lay.x_max:
                x += rng.uniform(5.5, 8.0)
                if lay.in_cross_street(x, 3.0) or rng.random() > 0.5 * traffic:
                    continue
                sub = str(rng.choice(["car", "van", "truck"], p=[0.8, 0.15, 0.05]))
                facing = (0.0 if side < 0 else np.pi) + rng.normal(0, 0.04)
                y = side * (lay.road_half - PARKING_WIDTH / 2 + rng.normal(0, 0.1))
                add(sub, Motion(x, y, facing, 0.0, facing=facing))
    # Vehicles in cross streets move along them but never enter the main street.
    for xc, wc in lay.cross_streets:
        for side in (1, -1):
            for _ in range(rng.integers(0, 3)):
                lane_x = xc + rng.choice([-1, 1]) * wc / 4
                y_lo = lay.road_half + lay.sidewalk + 2
                speed = rng.uniform(0, 6)
                y0 = side * rng.uniform(y_lo, y_lo + 60)
                heading = side * np.pi / 2  # driving away from the main street keeps them out of it
                add(vehicle_subtype(), Motion(lane_x, y0, heading, speed, facing=heading))
    # People: walking and standing on sidewalks (some in groups), crossing cross streets on the
    # main sidewalk line, and a few standing between parked cars (partly hidden).
    length = lay.x_max - lay.x_min
    for side in (1, -1):
        n = int(crowd * length / 20)
        for _ in range(n):
            x = rng.uniform(lay.x_min, lay.x_max)
            y = side * (lay.road_half + rng.uniform(0.4, lay.sidewalk - 0.3))
            if rng.random() < 0.7:
                heading = 0.0 if rng.random() < 0.5 else np.pi
                add(
                    "pedestrian",
                    Motion(x, y, heading, rng.uniform(0.7, 1.7), rng.uniform(0, 0.15), 0.5, rng.uniform(0, 6)),
                )
            else:
                for g in range(rng.integers(1, 4)):
                    facing = rng.uniform(-np.pi, np.pi)
                    add("pedestrian", Motion(x + 0.7 * g, y + rng.normal(0, 0.3), facing, 0.0, facing=facing))
        if lay.parking:
            for _ in range(int(crowd * length / 60)):
                x = rng.uniform(lay.x_min, lay.x_max)
                y = side * (lay.road_half - rng.uniform(0.3, 1.0))
                facing = rng.uniform(-np.pi, np.pi)
                add("pedestrian", Motion(x, y, facing, 0.0, facing=facing))
    for xc, wc in lay.cross_streets:
        for side in (1, -1):
            for _ in range(rng.integers(0, 4)):
                x = xc + rng.uniform(-wc / 2 - lay.sidewalk, wc / 2 + lay.sidewalk)
                y = side * (lay.road_half + lay.sidewalk + rng.uniform(1, 40))
                heading = side * np.pi / 2 if rng.random() < 0.5 else -side * np.pi / 2
                add("pedestrian", Motion(x, y, heading, rng.uniform(0.6, 1.5)))
    return agents


def draw_world(seed: int, num_frames: int) -> World:
    """The whole log drawn from ``seed``: same seed, same world."""
    rng = np.random.default_rng(seed)
    duration = num_frames * FRAME_INTERVAL
    speed = float(rng.uniform(3.0, 11.0))
    lay = _draw_layout(rng, speed * duration)
    lane = int(rng.integers(lay.lanes_per_direction))
    ego = Motion(
        0.0, lay.lane_center(1, lane), 0.0, speed, rng.uniform(0.0, 0.3), rng.uniform(0.15, 0.4), rng.uniform(0, 6)
    )
    lighting = draw_lighting(rng)
    static, lamps, counts = _draw_scenery(rng, lay)
    agents = _draw_agents(rng, lay, ego, duration)
    return World(seed, lay, lighting, static, lamps, agents, ego, num_frames, counts)
