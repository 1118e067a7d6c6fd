"""Ray-cast rendering of a synthetic world with open3d: camera images, z-depth, instance ids, 2D
boxes of the visible part with visible fraction, a roof lidar sweep, and the 3D ground truth.

Rendering happens in the ego frame of each frame (meshes are moved, rays stay fixed), so the
precomputed camera and lidar rays are reused for every frame of a log. The ground is the analytic
plane z = 0, shaded by world position (road, markings, kerbs, sidewalks, verges).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d
import scipy.ndimage
import scipy.spatial

from model.classes import CLASS_NAMES
from model.data.log import Camera, Rig
from model.data.synth.mesh import EMISSIVE, FACADE, FOLIAGE, GLASS, Mesh, merge
from model.data.synth.world import LANE_WIDTH, World
from model.geometry import invert_transform, transform_boxes, transform_points

GROUND_LIMIT = 400.0  # metres: the ground plane ends here (haze hides the edge)
BOX_RANGE = 80.0  # metres (BEV): objects farther from the ego get no 3D box
AGENT_RANGE = 140.0  # metres (BEV): objects farther than this are not even rendered
LIDAR_RANGE = 100.0
SHADOW_RANGE = 150.0  # metres (BEV): farther ground is not tested for sun shadows (haze hides them)
LAMP_RGB = np.array([1.0, 0.8, 0.55], np.float32)
#: Linear light (0..1, 1024 steps) to 8-bit grey level with gamma 2.2.
GAMMA_LUT = (np.power(np.linspace(0, 1, 1024), 1 / 2.2) * 255.0).astype(np.float32)


@dataclass
class RenderedCamera:
    """One camera's outputs: ``rgb`` [H, W, 3] uint8, ``depth`` [H, W] float32 z-depth metres (0 =
    sky), ``instances`` [H, W] uint16 track ids (0 = not an object), and its 2D boxes as manifest
    dicts (``track_id``, ``class``, ``xyxy``, ``visible_fraction``, ``pixels``)."""

    rgb: np.ndarray
    depth: np.ndarray
    instances: np.ndarray
    boxes_2d: list[dict]


@dataclass
class RenderedFrame:
    index: int
    timestamp: float
    T_world_ego: np.ndarray
    cameras: dict[str, RenderedCamera]
    lidar: np.ndarray  # [P, 4] float32, ego frame (x, y, z, intensity)
    boxes: list[dict]  # manifest box dicts, ego frame


def _hash2(ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
    """Deterministic pseudo-random values in [0, 1) per integer lattice cell."""
    h = (ix.astype(np.int64) * 73856093) ^ (iy.astype(np.int64) * 19349663)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFF).astype(np.float32) / 65536.0


def _turn_about_z(v: np.ndarray, T: np.ndarray, translate: bool = True) -> np.ndarray:
    """Apply a transform whose rotation is about z alone (ego to world) to ``v`` [N, 3] float32,
    column by column (much faster than a general matrix product on millions of points)."""
    c, s = np.float32(T[0, 0]), np.float32(T[1, 0])
    out = np.empty_like(v)
    out[:, 0] = c * v[:, 0] - s * v[:, 1]
    out[:, 1] = s * v[:, 0] + c * v[:, 1]
    out[:, 2] = v[:, 2]
    if translate:
        out += T[:3, 3].astype(np.float32)
    return out


def _triangles_by_instance(mesh: Mesh) -> dict[int, np.ndarray]:
    """The triangles ``[k, 3]`` of each object in ``mesh``, keyed by track id (one sort, not one
    scan of the whole mesh per object)."""
    objects = np.flatnonzero(mesh.instance)
    order = objects[np.argsort(mesh.instance[objects], kind="stable")]
    groups = np.split(order, np.flatnonzero(np.diff(mesh.instance[order])) + 1) if len(order) else []
    return {int(mesh.instance[g[0]]): mesh.triangles[g] for g in groups}


def _camera_rays(cam: Camera) -> np.ndarray:
    """Rays ``[H * W, 6]`` (origin, direction) in the ego frame, one per pixel in row-major order;
    directions have unit camera-z so a hit's ``t`` is its z-depth."""
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    return _rays_through(cam, u.ravel(), v.ravel())


def _rays_through(cam: Camera, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    Kinv = np.linalg.inv(cam.K)
    pix = np.stack([u, v, np.ones_like(u)], -1).astype(np.float64)
    d = (pix @ Kinv.T) @ cam.T_ego_cam[:3, :3].T
    o = np.broadcast_to(cam.T_ego_cam[:3, 3], d.shape)
    return np.concatenate([o, d], axis=1).astype(np.float32)


def lidar_rays(origin: np.ndarray, beams: int = 32, azimuths: int = 1024) -> np.ndarray:
    """Unit rays ``[beams * azimuths, 6]`` of a spinning lidar: elevations -30..+10 degrees."""
    elev = np.deg2rad(np.linspace(-30.0, 10.0, beams))
    az = np.linspace(-np.pi, np.pi, azimuths, endpoint=False)
    e, a = np.meshgrid(elev, az, indexing="ij")
    d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)
    return np.concatenate([np.broadcast_to(origin, d.shape), d], 1).astype(np.float32)


class Renderer:
    """Renders the frames of one world through one rig."""

    def __init__(self, world: World, rig: Rig, lidar_beams: int = 32, lidar_azimuths: int = 1024):
        self.world = world
        self.rig = rig
        cam_rays = [_camera_rays(c) for c in rig.cameras]
        self.all_rays = np.concatenate(cam_rays)
        ends = np.cumsum([len(r) for r in cam_rays])
        self.cam_slices = [slice(e - len(r), e) for e, r in zip(ends, cam_rays)]
        # Everything that depends on the rays alone is computed once per log: the rays stay fixed
        # in the ego frame and the ground is the plane z = 0 of every ego frame.
        self.origins = np.ascontiguousarray(self.all_rays[:, :3])
        self.dirs = np.ascontiguousarray(self.all_rays[:, 3:])
        o, d = self.origins, self.dirs
        self.ray_norm = np.linalg.norm(d, axis=1)
        self.dir_unit = d / self.ray_norm[:, None]
        with np.errstate(divide="ignore"):
            t_ground = np.where(d[:, 2] < -1e-6, -o[:, 2] / d[:, 2], np.inf).astype(np.float32)
        t_ground[t_ground * self.ray_norm > GROUND_LIMIT] = np.inf
        self.t_ground = t_ground
        self.ground_rays = np.flatnonzero(np.isfinite(t_ground))  # rays that reach the ground plane
        self.ground_points = np.zeros_like(d)
        self.ground_points[self.ground_rays] = (
            o[self.ground_rays] + t_ground[self.ground_rays, None] * d[self.ground_rays]
        )
        self.ground_points[:, 2] = 0.0
        self.ground_haze = np.zeros((len(d), 1), np.float32)
        self.ground_haze[self.ground_rays, 0] = 0.8 * (
            1 - np.exp(-t_ground[self.ground_rays] * self.ray_norm[self.ground_rays] / 450.0)
        )
        self.up = np.array([0.0, 0.0, 1.0], np.float32)
        self.ground_near = np.hypot(self.ground_points[:, 0], self.ground_points[:, 1]) < SHADOW_RANGE
        lighting = world.lighting
        f32 = np.float32
        self.exposure = f32(lighting.exposure)
        self.ambient = lighting.ambient_rgb.astype(f32)
        self.sun_rgb = lighting.sun_rgb.astype(f32)
        self.sky_horizon = lighting.sky_horizon.astype(f32) * f32(lighting.exposure)
        self.sky = self._sky(self.dir_unit, lighting)
        self._cam_from_ego = {c.name: invert_transform(c.T_ego_cam) for c in rig.cameras}
        # Sensor noise is drawn once per log and read at a random offset per image.
        self.noise = np.random.default_rng([world.seed, 11]).standard_normal(1 << 21, dtype=np.float32)
        self.vignettes = []
        for cam in rig.cameras:
            yy, xx = np.mgrid[0 : cam.height, 0 : cam.width]
            r2 = ((xx - cam.width / 2) / (cam.width / 2)) ** 2 + ((yy - cam.height / 2) / (cam.height / 2)) ** 2
            self.vignettes.append((1.0 - 0.18 * r2)[..., None].astype(f32))
        self.lidar_origin = rig.T_ego_lidar[:3, 3] if rig.T_ego_lidar is not None else np.array([0, 0, 1.85])
        self.lidar_rays = lidar_rays(self.lidar_origin, lidar_beams, lidar_azimuths) if lidar_beams else None
        lamps = world.lamps
        order = np.argsort(lamps[:, 0]) if len(lamps) else np.zeros(0, int)
        self.lamps = lamps[order].astype(np.float32)

    @staticmethod
    def _sky(dir_unit: np.ndarray, lighting) -> np.ndarray:
        """Linear sky colour ``[N, 3]`` per ray: horizon-to-zenith gradient and a sun glow (world
        and ego frames share the z axis; the glow ignores the ego's small yaw changes)."""
        up = np.clip(dir_unit[:, 2] * 2.5, 0, 1)[:, None] ** 0.7
        sky = lighting.sky_horizon + (lighting.sky_top - lighting.sky_horizon) * up
        if lighting.name != "night":
            sky = sky + lighting.sun_rgb * (np.maximum(0.0, dir_unit @ lighting.sun) ** 300 * 3.0)[:, None]
        return (sky * lighting.exposure).astype(np.float32)

    # --- scene ----------------------------------------------------------------------------------

    def _scene_mesh(self, t: float, T_ego_world: np.ndarray) -> tuple[Mesh, list]:
        """All geometry of time ``t`` in the ego frame, and the agents near the ego."""
        ego_yaw = float(np.arctan2(T_ego_world[1, 0], T_ego_world[0, 0]))
        meshes, poses, near = [self.world.static], [], []
        for agent in self.world.agents:
            x, y, yaw = agent.motion.pose(t)
            xe, ye, _ = transform_points(T_ego_world, np.array([x, y, 0.0]))
            if xe * xe + ye * ye < AGENT_RANGE**2:
                meshes.append(agent.mesh_at(t))
                poses.append((xe, ye, yaw + ego_yaw, len(meshes[-1].vertices)))
                near.append(agent)
        mesh = merge(meshes)
        n_static = len(self.world.static.vertices)
        mesh.vertices[:n_static] = transform_points(T_ego_world, mesh.vertices[:n_static])
        if poses:
            # One vectorised rigid motion for every agent vertex: rotate by its yaw, then move.
            x, y, yaw, counts = (np.array(c) for c in zip(*poses))
            c, s = np.repeat(np.cos(yaw), counts), np.repeat(np.sin(yaw), counts)
            v = mesh.vertices[n_static:]
            vx, vy = v[:, 0].copy(), v[:, 1].copy()
            v[:, 0] = c * vx - s * vy + np.repeat(x, counts)
            v[:, 1] = s * vx + c * vy + np.repeat(y, counts)
        return mesh, near

    # --- shading --------------------------------------------------------------------------------

    def ground_albedo(self, xw: np.ndarray, yw: np.ndarray) -> np.ndarray:
        """Albedo ``[N, 3]`` of the ground at world positions: asphalt with lane markings and zebra
        crossings, kerbs, tiled sidewalks, and verges beyond."""
        lay = self.world.layout
        ay = np.abs(yw)
        in_cross = np.zeros(len(xw), bool)
        near_cross = np.zeros(len(xw), bool)
        zebra = np.zeros(len(xw), bool)
        for xc, wc in lay.cross_streets:
            dx = np.abs(xw - xc)
            in_cross |= dx <= wc / 2
            near_cross |= dx <= wc / 2 + lay.sidewalk
            zebra |= (dx > wc / 2 + 0.5) & (dx < wc / 2 + 3.5) & (ay < lay.road_half) & (np.mod(yw, 1.2) < 0.6)
        road = (ay <= lay.road_half) | (in_cross & (ay > lay.road_half))
        walk = ~road & ((ay <= lay.road_half + lay.sidewalk) | near_cross)
        coarse = _hash2(np.floor(xw * 0.5), np.floor(yw * 0.5))
        fine = _hash2(np.floor(xw * 6), np.floor(yw * 6))
        out = np.empty((len(xw), 3), np.float32)
        # Asphalt, then paint on the main road outside cross streets.
        asphalt = 0.16 + 0.05 * coarse + 0.05 * fine
        out[:] = asphalt[:, None]
        lanes = lay.lanes_per_direction * LANE_WIDTH
        main = road & (ay <= lay.road_half) & ~in_cross
        centre = main & (np.abs(ay - 0.15) < 0.06)
        divider = np.zeros(len(xw), bool)
        for k in range(1, lay.lanes_per_direction):
            divider |= np.abs(ay - k * LANE_WIDTH) < 0.07
        divider &= main & (np.mod(xw, 9.0) < 3.0)
        edge = main & (np.abs(ay - lanes) < 0.08)
        out[centre] = (0.75, 0.6, 0.12)
        out[divider | edge | zebra] = 0.78
        # Sidewalks: light tiles with dark joints and a bright kerb stone.
        tile = 0.45 + 0.08 * _hash2(np.floor(xw), np.floor(yw))
        joint = (np.mod(xw, 1.0) < 0.04) | (np.mod(yw, 1.0) < 0.04)
        out[walk] = (tile[walk] * np.where(joint[walk], 0.7, 1.0))[:, None] * np.array([1.0, 0.98, 0.94], np.float32)
        kerb = walk & (ay > lay.road_half) & (ay < lay.road_half + 0.25)
        out[kerb] = 0.62
        verge = ~road & ~walk
        green = np.array([0.2, 0.3, 0.1], np.float32) * (0.7 + 0.6 * coarse[verge])[:, None]
        out[verge] = green + 0.05 * fine[verge, None]
        return out

    def surface_albedo(
        self, mesh: Mesh, prim: np.ndarray, p_ego: np.ndarray, n_ego: np.ndarray, T_world_ego: np.ndarray
    ) -> tuple:
        """Albedo ``[N, 3]``, emission ``[N, 3]`` and material ids ``[N]`` of mesh hits (triangle
        ids ``prim``, ego-frame points and normals), with procedural facades and foliage."""
        albedo = mesh.albedo[prim]
        material = mesh.material[prim]
        emission = np.zeros_like(albedo)
        lamps_on = self.world.lighting.lamps_on
        fac = np.flatnonzero(material == FACADE)
        if len(fac):
            p = _turn_about_z(p_ego[fac], T_world_ego)
            n = _turn_about_z(n_ego[fac], T_world_ego, translate=False)
            u = np.where(np.abs(n[:, 1]) > np.abs(n[:, 0]), p[:, 0], p[:, 1])
            u_in, z_in = np.mod(u, 3.0), np.mod(p[:, 2], 3.2)
            window = (u_in > 0.7) & (u_in < 2.3) & (z_in > 1.0) & (z_in < 2.6) & (p[:, 2] > 1.0)
            window &= np.abs(n[:, 2]) < 0.5
            albedo[fac[window]] = (0.1, 0.12, 0.15)
            if lamps_on:
                col, row = np.floor(u / 3.0), np.floor(p[:, 2] / 3.2)
                lit = window & (_hash2(col, row + 1000 * np.round(p[:, 1] + p[:, 0])) < 0.25)
                emission[fac[lit]] = (0.9, 0.7, 0.4)
        fol = np.flatnonzero(material == FOLIAGE)
        if len(fol):
            p = _turn_about_z(p_ego[fol], T_world_ego)
            noise = _hash2(np.floor(p[:, 0] * 3 + p[:, 2] * 5), np.floor(p[:, 1] * 3 - p[:, 2] * 4))
            albedo[fol] *= (0.6 + 0.8 * noise)[:, None]
        emi = material == EMISSIVE
        if emi.any():
            emission[emi] = albedo[emi] * (2.5 if lamps_on else 0.4)
        return albedo, emission, material

    def _lamp_light(self, p_world: np.ndarray, n_world: np.ndarray) -> np.ndarray:
        """Light ``[N, 3]`` from the four street lamps nearest along the street (no shadows)."""
        lamps = self.lamps
        if not len(lamps):
            return np.zeros_like(p_world)
        idx = np.searchsorted(lamps[:, 0], p_world[:, 0])
        light = np.zeros(len(p_world), np.float32)
        for off in (-2, -1, 0, 1):
            lamp = lamps[np.clip(idx + off, 0, len(lamps) - 1)]
            d = lamp - p_world
            dist2 = (d**2).sum(1)
            cos = np.maximum(0.0, (d * n_world).sum(1) / np.sqrt(dist2 + 1e-6))
            light += 20.0 * cos / (dist2 + 4.0)
        return light[:, None] * LAMP_RGB

    # --- frames ---------------------------------------------------------------------------------

    def render(self, index: int) -> RenderedFrame:
        world = self.world
        t = world.time(index)
        T_world_ego = world.T_world_ego(t)
        T_ego_world = invert_transform(T_world_ego)
        mesh, near = self._scene_mesh(t, T_ego_world)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(mesh.vertices), o3d.core.Tensor(mesh.triangles.astype(np.uint32)))
        rng = np.random.default_rng([world.seed, index, 7])
        f32 = np.float32

        hits = scene.cast_rays(o3d.core.Tensor(self.all_rays))
        t_mesh = hits["t_hit"].numpy()
        on_mesh = t_mesh < self.t_ground  # misses are +inf
        depth = np.where(on_mesh, t_mesh, self.t_ground)
        depth[~np.isfinite(depth)] = 0.0
        depth = depth.astype(f32)
        prim_all = hits["primitive_ids"].numpy()
        normals_all = hits["primitive_normals"].numpy()
        linear = self.sky.copy()
        # Shaded one camera at a time: the same arithmetic per ray, on arrays a sixth of the
        # size, which stay in the cache (memory traffic, not arithmetic, bounds this loop, and two
        # renderers side by side share the memory bus).
        for sl in self.cam_slices:
            mi = sl.start + np.flatnonzero(on_mesh[sl])  # rays whose first hit is a mesh
            ground = self.ground_rays[(self.ground_rays >= sl.start) & (self.ground_rays < sl.stop)]
            gi = ground[~on_mesh[ground]]  # rays whose first hit is the ground
            linear[mi], linear[gi] = self._shade(scene, mesh, mi, gi, t_mesh, prim_all, normals_all, T_world_ego)
        mi = np.flatnonzero(on_mesh)
        prim = prim_all[mi].astype(np.int64)

        inst_all = np.zeros(len(depth), np.uint16)
        inst_all[mi] = mesh.instance[prim]
        agents_by_id = {a.track_id: a for a in near}
        triangles_by_track = _triangles_by_instance(mesh)
        cameras = {}
        for cam, sl, vignette in zip(self.rig.cameras, self.cam_slices, self.vignettes):
            shape = (cam.height, cam.width)
            rgb = self._expose(linear[sl].reshape(shape + (3,)), vignette, rng)
            inst = inst_all[sl].reshape(shape)
            boxes_2d = self._boxes_2d(cam, inst, mesh, triangles_by_track, agents_by_id)
            cameras[cam.name] = RenderedCamera(rgb, depth[sl].reshape(shape), inst, boxes_2d)
        lidar = (
            self._lidar(scene, mesh, T_world_ego, rng) if self.lidar_rays is not None else np.zeros((0, 4), np.float32)
        )
        boxes = self._boxes_3d(near, t, T_ego_world, cameras, lidar)
        return RenderedFrame(index, t, T_world_ego, cameras, lidar, boxes)

    def _shade(self, scene, mesh: Mesh, mi, gi, t_mesh, prim_all, normals_all, T_world_ego):
        """Linear colours ``([M, 3], [G, 3])`` of the mesh hits ``mi`` and ground hits ``gi`` (ray
        indices): albedo, sun with shadows, sky ambient, street lamps, glass, distance haze."""
        lighting = self.world.lighting
        f32 = np.float32

        # Mesh hits: position and normal (turned towards the camera) in the ego frame, albedo.
        d_m = self.dirs[mi]
        p_m = self.origins[mi] + t_mesh[mi, None] * d_m
        prim = prim_all[mi].astype(np.int64)
        n_m = normals_all[mi]
        n_m *= np.where(np.einsum("ij,ij->i", n_m, d_m) > 0, f32(-1), f32(1))[:, None]
        albedo_m, emission_m, material = self.surface_albedo(mesh, prim, p_m, n_m, T_world_ego)
        # Ground hits: fixed points of the ego frame, normal +z, albedo by world position.
        p_g = self.ground_points[gi]
        pw_g = _turn_about_z(p_g, T_world_ego)
        albedo_g = self.ground_albedo(pw_g[:, 0], pw_g[:, 1])

        # Sun with shadows (one occlusion ray per sunlit point), sky ambient, street lamps.
        sun_ego = (T_world_ego[:3, :3].T @ lighting.sun).astype(f32)
        cos_m = np.maximum(f32(0), n_m @ sun_ego)
        lit_m = np.flatnonzero(cos_m > 0)
        cos_g = np.full(len(gi), max(0.0, float(sun_ego[2])), f32)
        # Shadows on the ground are looked for only within SHADOW_RANGE, where they can be seen.
        lit_g = np.flatnonzero((cos_g > 0) & self.ground_near[gi])
        starts = np.concatenate([p_m[lit_m] + f32(0.03) * n_m[lit_m], p_g[lit_g] + f32(0.03) * self.up])
        if len(starts):
            shadow = np.concatenate([starts, np.broadcast_to(sun_ego, starts.shape)], 1)
            blocked = scene.test_occlusions(o3d.core.Tensor(np.ascontiguousarray(shadow))).numpy()
            cos_m[lit_m[blocked[: len(lit_m)]]] = 0.0
            cos_g[lit_g[blocked[len(lit_m) :]]] = 0.0
        light_m = self.ambient * (f32(0.6) + f32(0.4) * n_m[:, 2:3]) + self.sun_rgb * cos_m[:, None]
        light_g = self.ambient + self.sun_rgb * cos_g[:, None]
        if lighting.lamps_on:
            strength = 1.0 if lighting.name == "night" else 0.3
            n_w = _turn_about_z(n_m, T_world_ego, translate=False)
            light_m += self._lamp_light(_turn_about_z(p_m, T_world_ego), n_w) * strength
            light_g += self._lamp_light(pw_g, self.up) * strength
        colour_m = (albedo_m * light_m + emission_m) * self.exposure
        colour_g = albedo_g * light_g * self.exposure
        glass = np.flatnonzero(material == GLASS)
        if len(glass):
            cos_view = np.abs(np.einsum("ij,ij->i", n_m[glass], self.dir_unit[mi[glass]]))
            fresnel = f32(0.15) + f32(0.6) * (1 - cos_view) ** 3
            colour_m[glass] += fresnel[:, None] * self.sky_horizon * f32(1.5 if lighting.name == "day" else 0.6)

        # Distance haze towards the horizon colour; the sky is the same for every frame.
        haze_m = f32(0.8) * (1 - np.exp(-t_mesh[mi] * self.ray_norm[mi] / f32(450.0)))[:, None]
        haze_g = self.ground_haze[gi]
        return colour_m + (self.sky_horizon - colour_m) * haze_m, colour_g + (self.sky_horizon - colour_g) * haze_g

    def _expose(self, linear: np.ndarray, vignette: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Camera response: exposure and vignetting, gamma (a lookup table), sensor noise; uint8."""
        level = np.clip(linear * vignette, 0.0, 1.0) * (len(GAMMA_LUT) - 1)
        img = GAMMA_LUT[level.astype(np.int32)]
        start = int(rng.integers(0, len(self.noise) - img.size))
        img += self.noise[start : start + img.size].reshape(img.shape) * self.world.lighting.noise_sigma
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)

    def _boxes_2d(self, cam: Camera, inst: np.ndarray, mesh: Mesh, triangles: dict, agents: dict) -> list[dict]:
        """2D boxes of the visible pixels of each object in one camera, with the fraction of the
        object's unoccluded, untruncated silhouette that is visible."""
        counts = np.bincount(inst.ravel())
        slices = scipy.ndimage.find_objects(inst.astype(np.int32))
        out = []
        for track_id in np.flatnonzero(counts[1:]) + 1:
            rows, cols = slices[track_id - 1]
            agent = agents[int(track_id)]
            full = self._silhouette_pixels(cam, mesh, triangles[int(track_id)])
            out.append(
                {
                    "track_id": int(track_id),
                    "class": CLASS_NAMES[agent.class_id],
                    "xyxy": [cols.start - 0.5, rows.start - 0.5, cols.stop - 0.5, rows.stop - 0.5],
                    "visible_fraction": round(float(min(1.0, counts[track_id] / max(full, 1.0))), 4),
                    "pixels": int(counts[track_id]),
                }
            )
        return out

    def _silhouette_pixels(self, cam: Camera, mesh: Mesh, tris: np.ndarray, budget: int = 40_000) -> float:
        """Pixels the object would cover alone, in an image without borders: each convex part is
        projected and its hull filled (on a grid coarsened to ``budget`` cells for huge
        silhouettes, supersampled for small ones). Objects reaching behind the camera are ray-cast
        instead (they cannot be projected). ``tris`` [k, 3] are the object's triangles."""
        used = np.unique(tris)
        p_cam = transform_points(self._cam_from_ego[cam.name], mesh.vertices[used])
        if (p_cam[:, 2] < 0.05).any():
            return self._silhouette_by_rays(cam, mesh, tris)
        uv = (p_cam @ cam.K.T)[:, :2] / p_cam[:, 2:3]
        lo, hi = np.floor(uv.min(0)), np.ceil(uv.max(0)) + 1
        step = max(0.25, float(np.sqrt(np.prod(hi - lo) / budget)))
        size = np.ceil((hi - lo) / step).astype(int) + 1
        canvas = np.zeros((size[1], size[0]), np.uint8)
        # Pixel centres at integers; 4 bits of sub-pixel precision.
        pts = np.round((uv - lo) / step * 16).astype(np.int32)
        part = mesh.part[used]
        order = np.argsort(part, kind="stable")
        for group in np.split(order, np.flatnonzero(np.diff(part[order])) + 1):
            hull = cv2.convexHull(pts[group])
            cv2.fillConvexPoly(canvas, hull, 1, lineType=cv2.LINE_8, shift=4)
        return float(np.count_nonzero(canvas)) * step * step

    def _silhouette_by_rays(self, cam: Camera, mesh: Mesh, tris: np.ndarray, budget: int = 1500) -> float:
        lo, hi = np.array([-cam.width, -cam.height]), np.array([2 * cam.width, 2 * cam.height])
        step = max(1, int(np.ceil(np.sqrt(float(np.prod(hi - lo)) / budget))))
        u, v = np.meshgrid(np.arange(lo[0], hi[0] + 1, step), np.arange(lo[1], hi[1] + 1, step))
        used = np.unique(tris)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor(mesh.vertices[used]), o3d.core.Tensor(np.searchsorted(used, tris).astype(np.uint32))
        )
        rays = _rays_through(cam, u.ravel(), v.ravel())
        return float(np.isfinite(scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()).sum()) * step * step

    def _lidar(self, scene, mesh: Mesh, T_world_ego: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One sweep ``[P, 4]``: ego-frame points with range noise and intensity from albedo."""
        rays = self.lidar_rays
        hits = scene.cast_rays(o3d.core.Tensor(rays))
        t_mesh = hits["t_hit"].numpy()
        o, d = rays[:, :3], rays[:, 3:]
        with np.errstate(divide="ignore"):
            t_ground = np.where(d[:, 2] < -1e-6, -o[:, 2] / d[:, 2], np.inf)
        on_mesh = t_mesh < t_ground
        rng_m = np.minimum(t_mesh, t_ground)
        keep = (rng_m < LIDAR_RANGE) & (rng_m > 1.0) & (rng.random(len(rays)) > 0.03)
        r = rng_m[keep] + rng.normal(0, 0.02, keep.sum())
        pts = o[keep] + r[:, None] * d[keep]
        prim = hits["primitive_ids"].numpy().astype(np.int64)[keep]
        albedo = np.empty((keep.sum(), 3), np.float32)
        m = on_mesh[keep]
        albedo[m] = mesh.albedo[prim[m]]
        pw = transform_points(T_world_ego, pts[~m])
        albedo[~m] = self.ground_albedo(pw[:, 0], pw[:, 1])
        intensity = np.clip(
            albedo @ np.array([0.3, 0.59, 0.11], np.float32) * 1.3 + rng.normal(0, 0.03, len(pts)), 0, 1
        )
        return np.concatenate([pts, intensity[:, None]], 1).astype(np.float32)

    def _boxes_3d(self, near: list, t: float, T_ego_world: np.ndarray, cameras: dict, lidar: np.ndarray) -> list[dict]:
        """Ego-frame 3D boxes of the objects within BOX_RANGE, with visibility and lidar counts."""
        best_vis: dict[int, float] = {}
        for cam in cameras.values():
            for b in cam.boxes_2d:
                best_vis[b["track_id"]] = max(best_vis.get(b["track_id"], 0.0), b["visible_fraction"])
        if not near:
            return []
        world = np.stack([agent.box_at(t) for agent in near])  # [A, 7] world frame
        boxes = transform_boxes(T_ego_world, world)
        keep = np.flatnonzero(np.hypot(boxes[:, 0], boxes[:, 1]) <= BOX_RANGE)
        boxes = boxes[keep]
        # Lidar points inside each box: candidates within the box's half-diagonal, then the exact
        # test in the box frame.
        radii = 0.5 * np.linalg.norm(boxes[:, 3:6], axis=1)
        candidates = scipy.spatial.cKDTree(lidar[:, :3]).query_ball_point(boxes[:, :3], radii) if len(lidar) else []
        out = []
        for k, (i, box) in enumerate(zip(keep, boxes)):
            agent = near[i]
            l, w, h = box[3:6]
            inside = 0
            if len(lidar):
                rel = lidar[candidates[k], :3] - box[:3]
                cs, sn = np.cos(box[6]), np.sin(box[6])
                along, across = rel[:, 0] * cs + rel[:, 1] * sn, -rel[:, 0] * sn + rel[:, 1] * cs
                inside = int(
                    ((np.abs(along) <= l / 2) & (np.abs(across) <= w / 2) & (np.abs(rel[:, 2]) <= h / 2)).sum()
                )
            out.append(
                {
                    "track_id": agent.track_id,
                    "class": CLASS_NAMES[agent.class_id],
                    "subtype": agent.subtype,
                    "center": [round(float(v), 4) for v in box[:3]],
                    "size": [round(float(v), 4) for v in (l, w, h)],
                    "yaw": round(float(box[6]), 5),
                    "visibility": round(best_vis.get(agent.track_id, 0.0), 4),
                    "lidar_points": inside,
                }
            )
        return out
