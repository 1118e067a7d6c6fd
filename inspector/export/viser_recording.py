"""``.viser`` recordings: the inspector's 3D scene over a log's frames, played back by the viser
client without a server (the static site in ``web/`` does this). The scene is drawn by the same
:class:`~inspector.scene_nodes.SceneNodes` as a browser tab, into a server with no clients whose
scene messages are serialised with the log's frame timing. Every decoder block is drawn, the last
one shown: the client's scene tree switches the others on (``/ego/results/1/blocks/<k>``).
"""

from __future__ import annotations

import socket
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import viser
from viser.infra import StateSerializer

from inspector.export.formats import output_paths
from inspector.frame_view import DrawOptions, ResultDrawables, block_drawables, result_drawables
from inspector.scene_nodes import SceneNodes
from model.atomic import atomic_write_bytes
from model.data.log import Log
from model.detector.inspection import Inspection, frames_and_results

#: Playback period (seconds) between frames when a log's timestamps do not advance.
DEFAULT_PERIOD = 0.5
#: What a recording is turned into: ``.viser`` bytes (``serialize``), an HTML page (``as_html``).
Recording = TypeVar("Recording")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def every_block(drawn: ResultDrawables | None, options: DrawOptions) -> list[ResultDrawables] | None:
    """What each decoder block of ``drawn``'s result shows (None without a result)."""
    if drawn is None:
        return None
    return [block_drawables(drawn, k, options) for k in range(len(drawn.result.trace.layers))]


def record_logs(
    log: Log,
    inspection: Inspection | None,
    variants: list[str | None],
    progress=None,
    finish: Callable[[StateSerializer], Recording] = StateSerializer.serialize,
) -> list[Recording]:
    """The recordings of ``log``, one under each of ``variants`` (None: the log alone), made in one
    pass over the log so that each frame's backbone runs once for all of them: a server with no
    clients per recording, whose scene messages are recorded with the log's frame timing and then
    turned into what ``finish`` makes of its serializer (the ``.viser`` bytes by default, the
    viser client's page with ``StateSerializer.as_html``). ``progress()`` after each frame of each
    recording."""
    servers = []
    try:
        recordings = []
        for _ in variants:
            server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
            servers.append(server)
            server.initial_camera.position = (-14.0, 0.0, 9.0)
            server.initial_camera.look_at = (8.0, 0.0, 0.0)
            # One slot: every decoder block drawn, the last shown (the others switched on in the scene tree).
            recordings.append((server, SceneNodes(server.scene, log.rig, slots=1), server.get_scene_serializer()))
        options = DrawOptions()
        shown = [v for v in variants if v]
        for i, (frame, results) in enumerate(frames_and_results(inspection, log.frames, shown, layers=True)):
            images = [frame.image(c.name) for c in log.rig.cameras]
            nxt = log.frames[i + 1].timestamp - frame.timestamp if i + 1 < len(log) else DEFAULT_PERIOD
            for variant, (server, nodes, serializer) in zip(variants, recordings):
                with server.atomic():
                    nodes.show_frame(frame, images, options)
                    drawn = result_drawables(frame, results.get(variant), options)
                    nodes.show_result(frame, drawn, options, every_block(drawn, options))
                serializer.insert_sleep(nxt if nxt > 0 else DEFAULT_PERIOD)
                if progress:
                    progress()
        return [finish(serializer) for _, _, serializer in recordings]
    finally:
        for server in servers:
            server.stop()


def export_viser(
    logs: list[Log], inspection: Inspection | None, variants: list[str], out: Path, progress=None
) -> list[Path]:
    """One ``<log>-<variant>.viser`` per log and variant (``<log>.viser`` without a model) in ``out``."""
    written = []
    for log in logs:
        shown = variants or [None]
        paths = output_paths("viser", [log.name], variants, Path(out))
        for path, recording in zip(paths, record_logs(log, inspection, shown, progress)):
            atomic_write_bytes(path, recording)
            written.append(path)
    return written
