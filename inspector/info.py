"""``priorlens info``: validate a log and print its rig, frames and object statistics.

:func:`log_statistics` computes everything printed (a plain dict, JSON-serialisable);
:func:`format_info` lays it out as fixed-width text; :func:`statistics_markdown` gives the objects
table in markdown for READMEs. :func:`run_info` is the command's thin shell.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from model.classes import CLASS_NAMES
from model.data.log import Log, read_log
from model.geometry import wrap_yaw

#: Edges (metres) of the BEV distance bands; a band holds ``lower <= d < upper``, the last is open.
DISTANCE_EDGES: tuple[float, ...] = (0.0, 20.0, 30.0, 40.0, 50.0, 60.0)
DISTANCE_BANDS: tuple[str, ...] = ("0-20", "20-30", "30-40", "40-50", "50-60", ">60")


def distance_band(boxes: np.ndarray) -> np.ndarray:
    """Index into :data:`DISTANCE_BANDS` ``[N]`` of boxes ``[N, 7]`` by BEV distance from the ego
    origin, ``hypot(x, y)`` in metres."""
    d = np.hypot(boxes[:, 0], boxes[:, 1])
    return np.digitize(d, DISTANCE_EDGES[1:])  # 0 for d < 20, ..., 5 for d >= 60


def camera_pose(T_ego_cam: np.ndarray) -> dict[str, Any]:
    """Position (metres, ego frame), heading and pitch (degrees) of a camera's optical axis.

    Heading is counter-clockwise about +z from +x, in [-180, 180); pitch is positive looking down.
    """
    axis = T_ego_cam[:3, 2]  # camera +z (OpenCV: forward) in the ego frame
    heading = float(np.degrees(wrap_yaw(np.arctan2(axis[1], axis[0]))))
    pitch = float(np.degrees(np.arcsin(np.clip(-axis[2], -1.0, 1.0))))
    return {
        "position": [round(float(v), 3) for v in T_ego_cam[:3, 3]],
        "heading_deg": round(heading, 2) + 0.0,  # + 0.0 turns -0.0 into 0.0
        "pitch_deg": round(pitch, 2) + 0.0,
    }


def _own_time(log: Log, camera: str) -> dict[str, Any]:
    """How far a camera fires from its frames: the largest time offset (ms) and ego movement (m)
    between the frame's pose and the camera's own (None where no frame poses it)."""
    poses = [(fr, fr.camera_poses[camera]) for fr in log.frames if camera in fr.camera_poses]
    if not poses:
        return {"own_time_ms": None, "own_pose_m": None}
    return {
        "own_time_ms": round(max(abs(p.timestamp - fr.timestamp) for fr, p in poses) * 1e3, 2),
        "own_pose_m": round(max(float(np.linalg.norm((p.T_world_ego - fr.T_world_ego)[:3, 3])) for fr, p in poses), 3),
    }


def log_statistics(log: Log, count_lidar: bool = True) -> dict[str, Any]:
    """Everything ``priorlens info`` reports about a log, as plain Python values.

    Reads only the manifest, except with ``count_lidar``, which loads each lidar sweep to count its
    points. Keys: ``name``, ``path``, ``source``, ``cameras`` (list of dicts: name, width, height,
    fx, fy, cx, cy in pixels, position, heading_deg, pitch_deg; ``own_time_ms`` and ``own_pose_m``,
    the largest offset of the camera's own time and ego pose from its frames', None where the log
    poses its cameras with the frames), ``lidar_mount`` (position, or
    None), ``frames``, ``duration_s`` (last minus first timestamp), ``classes``,
    ``distance_bands``, ``tracks`` (class -> unique track ids), ``boxes`` (class -> band -> box
    instances), ``boxes_2d`` (class -> 2D boxes over all cameras, or None when no frame has any),
    ``lidar_sweeps``, ``lidar_points_mean`` (None when not counted or no sweeps), ``dense``
    (kind -> frames that carry it for every camera).
    """
    cameras = []
    for cam in log.rig.cameras:
        K = cam.K
        cameras.append(
            {
                "name": cam.name,
                "width": cam.width,
                "height": cam.height,
                "fx": float(K[0, 0]),
                "fy": float(K[1, 1]),
                "cx": float(K[0, 2]),
                "cy": float(K[1, 2]),
                **camera_pose(cam.T_ego_cam),
                **_own_time(log, cam.name),
            }
        )
    mount = log.rig.T_ego_lidar
    lidar_mount = None if mount is None else camera_pose(mount)["position"]

    tracks: dict[str, set[int]] = {c: set() for c in CLASS_NAMES}
    boxes = {c: dict.fromkeys(DISTANCE_BANDS, 0) for c in CLASS_NAMES}
    boxes_2d = dict.fromkeys(CLASS_NAMES, 0)
    has_2d = False
    for fr in log.frames:
        bands = distance_band(fr.boxes)
        for cls_id, track, band in zip(fr.classes, fr.track_ids, bands, strict=True):
            name = CLASS_NAMES[cls_id]
            tracks[name].add(int(track))
            boxes[name][DISTANCE_BANDS[band]] += 1
        for b2d in fr.boxes_2d.values():
            has_2d = True
            for cls_id in b2d.classes:
                boxes_2d[CLASS_NAMES[cls_id]] += 1

    sweeps = [fr for fr in log.frames if fr.lidar_file is not None]
    points_mean = None
    if count_lidar and sweeps:
        points_mean = float(np.mean([len(fr.lidar()) for fr in sweeps]))

    cam_names = set(log.rig.camera_names)
    dense = {
        "depth": sum(set(fr.depth_files) == cam_names for fr in log.frames),
        "instances": sum(set(fr.instance_files) == cam_names for fr in log.frames),
    }
    times = [fr.timestamp for fr in log.frames]
    return {
        "name": log.name,
        "path": str(log.path),
        "source": log.source,
        "cameras": cameras,
        "lidar_mount": lidar_mount,
        "frames": len(log.frames),
        "duration_s": float(max(times) - min(times)),
        "classes": list(CLASS_NAMES),
        "distance_bands": list(DISTANCE_BANDS),
        "tracks": {c: len(t) for c, t in tracks.items()},
        "boxes": boxes,
        "boxes_2d": boxes_2d if has_2d else None,
        "lidar_sweeps": len(sweeps),
        "lidar_points_mean": points_mean,
        "dense": dense,
    }


# --- layout -------------------------------------------------------------------------------------


def _table(header: list[str], rows: list[list[str]], indent: str = "  ") -> list[str]:
    """Fixed-width text table; the first column is left-aligned, the others right-aligned."""
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        first = cells[0].ljust(widths[0])
        rest = [c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True)]
        return (indent + "  ".join([first, *rest])).rstrip()

    return [line(header), *(line(r) for r in rows)]


def _source_text(source: Any) -> str:
    if isinstance(source, dict):
        if not source:
            return "-"
        return ", ".join(f"{k}={v if isinstance(v, str) else json.dumps(v)}" for k, v in source.items())
    return json.dumps(source)


def _object_rows(stats: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Header and rows (one per class, then the total) of the objects table."""
    bands = stats["distance_bands"]
    with_2d = stats["boxes_2d"] is not None
    header = ["class", "tracks", *(f"{b} m" for b in bands), "boxes"] + (["2D boxes"] if with_2d else [])
    rows = []
    for c in stats["classes"]:
        per_band = [stats["boxes"][c][b] for b in bands]
        row = [c, stats["tracks"][c], *per_band, sum(per_band)] + ([stats["boxes_2d"][c]] if with_2d else [])
        rows.append(row)
    total = ["all"] + [sum(r[i] for r in rows) for i in range(1, len(header))]
    return header, [[str(v) for v in r] for r in [*rows, total]]


def format_info(stats: dict[str, Any], checked: str) -> str:
    """The text ``priorlens info`` prints for :func:`log_statistics` output. ``checked`` says what
    was validated (one line)."""
    n, duration = stats["frames"], stats["duration_s"]
    rate = f" ({(n - 1) / duration:.1f} Hz)" if n > 1 and duration > 0 else ""
    out = [
        f"log       {stats['name']}  ({stats['path']})",
        f"source    {_source_text(stats['source'])}",
        f"checked   {checked}",
        f"frames    {stats['frames']} over {stats['duration_s']:.2f} s{rate}",
        "",
        "cameras   (K in pixels; x, y, z in metres, ego frame; heading ccw from +x, pitch down, degrees)",
    ]
    header = ["name", "size", "fx", "fy", "cx", "cy", "x", "y", "z", "heading", "pitch"]
    rows = [
        [c["name"], f"{c['width']}x{c['height']}"]
        + [f"{c[k]:.1f}" for k in ("fx", "fy", "cx", "cy")]
        + [f"{v:.2f}" for v in c["position"]]
        + [f"{c['heading_deg']:.1f}", f"{c['pitch_deg']:.1f}"]
        for c in stats["cameras"]
    ]
    out += _table(header, rows)
    own = [c for c in stats["cameras"] if c.get("own_time_ms") is not None]
    if own:
        worst = max(own, key=lambda c: c["own_pose_m"])
        out.append(
            f"          each camera posed at its own time: up to {max(c['own_time_ms'] for c in own):.1f} ms and "
            f"{worst['own_pose_m']:.2f} m ({worst['name']}) from its frame's pose"
        )
    mount = stats["lidar_mount"]
    out.append("lidar     " + ("none" if mount is None else "mount at x={:.2f} y={:.2f} z={:.2f} m".format(*mount)))
    out += ["", "objects   (box instances by BEV distance from the ego; tracks are unique track ids)"]
    out += _table(*_object_rows(stats))
    out.append("")
    if stats["lidar_sweeps"] == 0:
        lidar = "no sweeps"
    elif stats["lidar_points_mean"] is None:
        lidar = f"{stats['lidar_sweeps']} sweeps (points not counted with --quick)"
    else:
        lidar = f"{stats['lidar_points_mean']:.1f} points per sweep (mean of {stats['lidar_sweeps']} sweeps)"
    out.append(f"lidar     {lidar}")
    dense = ", ".join(f"{k} {v}/{n} frames" for k, v in stats["dense"].items())
    out.append(f"dense GT  {dense}" + ("" if any(stats["dense"].values()) else " (none)"))
    return "\n".join(out)


def statistics_markdown(stats: dict[str, Any]) -> str:
    """Markdown table of tracks and box instances per class and BEV distance band (metres)."""
    header, rows = _object_rows(stats)
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join([":---"] + ["---:"] * (len(header) - 1)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


# --- command ------------------------------------------------------------------------------------


def _progress(frames: list) -> Any:
    from tqdm import tqdm

    # disable=None: no bar when stderr is not a terminal; leave=False: an error prints on a clean line.
    return tqdm(frames, desc="checking files", unit="frame", file=sys.stderr, leave=False, disable=None)


def run_info(path: str | Path, quick: bool = False) -> int:
    """Validate the log at ``path`` (manifest; unless ``quick``, every file) and print its summary.

    Raises :class:`model.data.log.LogFormatError` on the first problem; returns 0 otherwise.
    """
    log = read_log(path)
    if quick:
        checked = "manifest only (--quick)"
    else:
        log.validate_files(progress=_progress)
        checked = "manifest and every file (images, dense maps, lidar) decode with the rig's sizes"
    print(format_info(log_statistics(log, count_lidar=not quick), checked))
    return 0
