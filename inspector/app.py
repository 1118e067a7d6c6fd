"""The live browser inspector: a viser server showing one frame of a log at a time.

The scene is the ego frame of the current frame: camera frustums with their images, ground-truth
boxes, the lidar sweep, a grid and axes. Geometry comes from :mod:`inspector.scene`; this module
only moves arrays to the screen.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import viser

from inspector.scene import (
    camera_frustum_pose,
    camera_mosaic,
    ego_segments,
    frame_summary,
    frustum_image,
    ground_truth_segments,
    lidar_colors,
    mosaic_order,
)
from model.data.log import Log, find_logs, read_log

FRUSTUM_SCALE = 0.8  # viser normalises a frustum's volume to this size (about metres)
FRUSTUM_COLOR = (60, 60, 60)
JPEG_QUALITY = 80


def _add_frustums(server: viser.ViserServer, log: Log) -> list[viser.CameraFrustumHandle]:
    """One frustum per camera of the rig, named like the physical tree: /ego/cameras/NAME."""
    frustums = []
    for camera in log.rig.cameras:
        wxyz, position, fov_y, aspect = camera_frustum_pose(camera)
        frustums.append(
            server.scene.add_camera_frustum(
                f"/ego/cameras/{camera.name}",
                fov=fov_y,
                aspect=aspect,
                scale=FRUSTUM_SCALE,
                color=FRUSTUM_COLOR,
                thickness=1.5,
                thickness_units="screen",
                format="jpeg",
                jpeg_quality=JPEG_QUALITY,
                wxyz=wxyz,
                position=position,
            )
        )
    return frustums


def serve(logs: list[str], host: str = "127.0.0.1", port: int = 8080, block: bool = True) -> viser.ViserServer | None:
    """Serve the inspector on the logs named by ``logs`` (see :func:`find_logs`).

    With ``block`` it plays frames until interrupted (Ctrl-C) and stops the server; without, it
    plays on a daemon thread and returns the server for the caller to stop.
    """
    log_paths = find_logs(logs)
    opened = [read_log(p) for p in log_paths]
    names = [p.name for p in log_paths]
    if len(set(names)) < len(names):
        names = [str(p) for p in log_paths]
    log = opened[0]

    server = viser.ViserServer(host=host, port=port, label="priorlens", verbose=False)
    server.gui.configure_theme(control_width="large", show_share_button=False)
    server.scene.set_up_direction("+z")
    # New clients (and "Reset view") look forward from behind and above the ego vehicle.
    server.initial_camera.position = (-14.0, 0.0, 9.0)
    server.initial_camera.look_at = (8.0, 0.0, 0.0)

    server.scene.add_grid("/ego/grid", width=100.0, height=100.0, cell_size=1.0, section_size=10.0)
    server.scene.add_frame("/ego/axes", axes_length=1.0, axes_radius=0.03)
    ego, ego_colors = ego_segments()
    server.scene.add_line_segments("/ego/vehicle", ego, ego_colors, thickness=2.0, thickness_units="screen")
    frustums = _add_frustums(server, log)
    # The viser client rejects empty buffers: start from one hidden placeholder and hide a layer
    # rather than emptying it.
    boxes = server.scene.add_line_segments(
        "/ego/boxes", np.zeros((1, 2, 3)), (0, 0, 0), thickness=2.5, thickness_units="screen", visible=False
    )
    lidar = server.scene.add_point_cloud(
        "/ego/lidar", np.zeros((1, 3)), (0, 0, 0), point_size=0.06, point_shape="circle", visible=False
    )

    lock = threading.RLock()  # GUI callbacks run on a thread pool, playback on its own thread

    with server.gui.add_folder("Playback"):
        if len(opened) > 1:
            log_dropdown = server.gui.add_dropdown("Log", names, initial_value=names[0])

            @log_dropdown.on_update
            def _(_) -> None:
                nonlocal log, frustums
                with lock:
                    log = opened[names.index(log_dropdown.value)]
                    for frustum in frustums:
                        frustum.remove()
                    frustums = _add_frustums(server, log)  # the rig may differ
                    frame_slider.value = 0
                    frame_slider.max = len(log) - 1
                    show_frame()  # also when the slider stayed at 0

        frame_slider = server.gui.add_slider("Frame", min=0, max=len(log) - 1, step=1, initial_value=0)

        @frame_slider.on_update
        def _(_) -> None:
            show_frame()

        playing = server.gui.add_checkbox("Play", initial_value=False)
        fps = server.gui.add_slider("FPS", min=1, max=30, step=1, initial_value=10)
        info = server.gui.add_markdown("")

    with server.gui.add_folder("Cameras"):
        # The six views side by side with their ground-truth 2D boxes (the frustums in the 3D
        # view carry the same images).
        mosaic = server.gui.add_image(np.zeros((2, 3, 3), np.uint8), format="jpeg", jpeg_quality=JPEG_QUALITY)

    with server.gui.add_folder("Layers"):
        show_boxes = server.gui.add_checkbox("Boxes", initial_value=True)
        show_lidar = server.gui.add_checkbox("Lidar", initial_value=True)
        show_images = server.gui.add_checkbox("Images on frustums", initial_value=True)

        @show_boxes.on_update
        @show_lidar.on_update
        @show_images.on_update
        def _(_) -> None:
            show_frame()

    def show_frame() -> None:
        """Draw the frame under the slider; images are read (and dropped) per frame."""
        with lock:
            position = min(frame_slider.value, len(log) - 1)
            frame = log.frames[position]
            segments, segment_colors = ground_truth_segments(frame.boxes, frame.classes)
            points = frame.lidar() if show_lidar.value else None
            full = [frame.image(c.name) for c in log.rig.cameras]
            images = [frustum_image(img) if show_images.value else None for img in full]
            order = mosaic_order(log.rig.camera_names)
            boxes_2d = [frame.boxes_2d.get(log.rig.cameras[i].name) for i in order]
            tiles = camera_mosaic(
                [full[i] for i in order],
                [log.rig.cameras[i].name for i in order],
                [(b.xyxy, b.classes) if b is not None else (np.zeros((0, 4)), np.zeros(0, int)) for b in boxes_2d],
            )
            with server.atomic():
                if len(segments) > 0:
                    boxes.points, boxes.colors = segments, segment_colors
                boxes.visible = show_boxes.value and len(segments) > 0
                if points is not None and len(points) > 0:
                    lidar.points, lidar.colors = points[:, :3], lidar_colors(points)
                lidar.visible = points is not None and len(points) > 0
                for frustum, image in zip(frustums, images):
                    frustum.image = image
                mosaic.image = tiles
                info.content = frame_summary(position, len(log) - 1, frame.index, frame.timestamp, frame.classes)

    def play_forever() -> None:
        while True:
            if playing.value:
                frame_slider.value = (frame_slider.value + 1) % len(log)
            time.sleep(1.0 / fps.value)

    show_frame()
    print(f"priorlens inspector: http://{host}:{server.get_port()}", flush=True)
    if not block:
        threading.Thread(target=play_forever, daemon=True).start()
        return server
    try:
        play_forever()
    finally:
        server.stop()
