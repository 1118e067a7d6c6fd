"""The inspector's server: the address checks, the logs opened (a bad one reported and skipped),
the decoders and detector files served, and the viser server whose every browser tab gets a
:class:`inspector.app.ClientView`, with the loop that plays and stages for the tabs."""

from __future__ import annotations

import errno
import ipaddress
import socket
import sys
import threading
import time
from pathlib import Path

import viser

from inspector.app import ClientView, Shared
from inspector.memory import MemoryReturner
from inspector.prefetch import Prefetcher
from inspector.tabs.failures import IndexBuild, default_index_folder
from model.data.log import Log, find_logs, read_log
from model.detector.inspection import CACHE_BYTES, Inspection
from model.detector.kinds import KINDS, files_by_kind, open_files
from model.detector.zoo import SHIPPED, available
from model.errors import UserError
from model.failure_index import FailureIndex, decoder_detector, detector_specs
from model.priors.training import check_one_image_size


def open_logs_tolerantly(paths: list[str]) -> tuple[list[Log], list[str], list[str]]:
    """Logs, their display names, and one line per log that failed to open (it is skipped)."""
    logs, errors = [], []
    for path in find_logs(paths):
        try:
            logs.append(read_log(path))
        except UserError as e:
            errors.append(str(e))
    names = [log.path.name for log in logs]
    if len(set(names)) < len(names):
        names = [str(log.path) for log in logs]
    return logs, names, errors


def check_address(host: str, port: int) -> None:
    """A one-line error unless ``host`` is an address this machine can bind and ``port`` is free
    there (``0`` picks a free one): viser would otherwise move to another port without a word."""
    if not host or any(c.isspace() for c in host):
        raise UserError(f"--host: expected an address such as 127.0.0.1, got {host!r}")
    if not 0 <= port <= 65535:
        raise UserError(f"--port: expected 0 to 65535 (0: any free port), got {port}")
    if port == 0:
        return
    try:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as s:
            # As the server binds (asyncio sets SO_REUSEADDR): a port whose last inspector has exited
            # and left only TIME-WAIT connections is free; one another socket listens on is not.
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, port))
    except socket.gaierror:
        raise UserError(f"--host: {host!r} is not an address of this machine") from None
    except OSError as e:
        if e.errno == errno.EADDRINUSE:
            raise UserError(f"--port: {port} is in use on {host}; pick another, or --port 0 for any free one") from None
        raise UserError(f"--host/--port: cannot listen on {host}:{port} ({e.strerror})") from None


def browser_url(host: str, port: int) -> str:
    """The address a browser opens for ``host`` and ``port``: an IPv6 address in brackets
    (``http://[::1]:8080``), its zone's ``%`` as ``%25``."""
    if ":" in host:
        host = "[" + host.replace("%", "%25") + "]"
    return f"http://{host}:{port}"


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _served_keys(inspection, checkpoints, backbone, files) -> dict[str, str]:
    """The content key (:meth:`DetectorSpec.key`) of each variant served: an index built from other
    checkpoints or files of one of them is stale."""
    if inspection is None:
        return {}
    specs = detector_specs(checkpoints, list(inspection.checkpoints), backbone=backbone, files=files)
    return {name: spec.key() for name, spec in specs.items()}


def serve(
    logs: list[str],
    checkpoints: str | Path | None = SHIPPED,
    backbone: str | Path | None = None,
    host: str = "127.0.0.1",
    port: int = 8080,
    block: bool = True,
    cache_bytes: int = CACHE_BYTES,
    results: dict[str, str] | None = None,
    traces: dict[str, str] | None = None,
    precision: str = "auto",
    index: str | Path | None = None,
    files: dict[str, dict[str, str]] | None = None,
) -> viser.ViserServer | None:
    """Serve the inspector on the logs named by ``logs`` (see :func:`find_logs`) with the decoders
    in ``checkpoints`` (``None``: logs only); ``cache_bytes`` bounds the memory of the cached
    priors and decoder results; ``results``: name -> nuScenes results file, each shown as one
    more detector (it needs the backbone of ``checkpoints`` for the priors the views draw);
    ``traces``: name -> decoder trace file (docs/trace-format.md), each one more detector too;
    ``files``: more detectors of any kind of :data:`model.detector.kinds.KINDS`, kind -> name ->
    file (``results`` and ``traces`` are two of them);
    ``precision``: the backbone's arithmetic (``auto``: bfloat16 on CPUs with AMX, float32 elsewhere;
    ``model.priors.sources.PRECISIONS``).

    With ``block`` it plays frames until interrupted (Ctrl-C) and stops the server; without, it
    returns the server (with ``server.views``, the live :class:`ClientView` of each tab) for the
    caller to stop.
    """
    check_address(host, port)
    if port == 0:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
            s.bind((host, 0))
            port = s.getsockname()[1]
    opened, names, errors = open_logs_tolerantly(logs)
    for e in errors:
        print(f"priorlens: warning: skipped a log: {e}", file=sys.stderr)
    if not opened:
        raise UserError(f"logs: none of {', '.join(logs)} could be opened")
    inspection = None
    files = files_by_kind(files, results=results, traces=traces)
    plugged = {}
    if files:
        if checkpoints is None:
            flag = f"--{KINDS[next(iter(files))].option}"
            raise UserError(f"{flag}: the views need the backbone of --checkpoints; drop --no-model")
        plugged = open_files(files, opened)
    if checkpoints is not None and (available(checkpoints) or plugged):
        inspection = Inspection(
            backbone or Path(checkpoints) / "backbone", checkpoints, plugged, cache_bytes, precision=precision
        )
        for e in inspection.validate():  # every checkpoint is loaded before the URL is printed
            print(f"priorlens: warning: skipped a decoder: {e}", file=sys.stderr)
        if not inspection.variants:
            inspection = None
    if inspection is not None:
        for log in opened:
            check_one_image_size(log.rig, log.path)
            domain = inspection.out_of_domain(log, None)
            if domain:
                print(f"priorlens: warning: {log.name}: {domain}", file=sys.stderr)
    failure_index = None
    if index is not None:
        failure_index = FailureIndex.open(index)
        indexed = [log for log in opened if log.name in failure_index.log_names()]
        if not indexed:
            raise UserError(f"--index: {index} was built from other logs than these (rebuild: priorlens mine)")
        failure_index.check(indexed)  # a stale index is one line
        failure_index.check_keys(_served_keys(inspection, checkpoints, backbone, files))
    keys = _served_keys(inspection, checkpoints, backbone, files)
    cached = default_index_folder(opened, list(inspection.variants)) if inspection is not None else None
    if failure_index is None and cached is not None and (cached / "index.json").is_file():
        try:  # the Failures tab's last build, if it still holds: the same logs, every variant's files
            found = FailureIndex.open(cached, opened)
            built = {v.get("name"): v.get("key") for v in found.manifest.get("variants", [])}
            if all(keys.get(v) is not None and built.get(v) == keys[v] for v in inspection.variants):
                failure_index = found
                print(f"priorlens: the Failures tab opens the index it built before, {cached}")
        except UserError:
            pass
    prefetch = Prefetcher(inspection) if inspection else None
    shared = Shared(opened, names, errors, inspection, prefetch=prefetch, index=failure_index)
    if failure_index is None and inspection is not None:  # the Failures tab offers to build one
        detectors = {v: decoder_detector(inspection, v) for v in inspection.variants}
        shared.index_build = IndexBuild(opened, detectors, cached, keys=keys)
    if not is_loopback(host):
        print(
            f"priorlens: warning: serving on {host}: anyone who can reach this address can use the inspector",
            file=sys.stderr,
        )
    server = viser.ViserServer(host=host, port=port, label="priorlens", verbose=False)
    views: dict[int, ClientView] = {}
    server.views = views  # type: ignore[attr-defined]
    server.shared = shared  # type: ignore[attr-defined]

    @server.on_client_connect
    def _(client: viser.ClientHandle) -> None:
        views[client.client_id] = ClientView(client, shared)

    @server.on_client_disconnect
    def _(client: viser.ClientHandle) -> None:
        views.pop(client.client_id, None)

    memory = MemoryReturner()

    def play_forever() -> None:
        while True:
            now = time.monotonic()
            for view in list(views.values()):
                try:
                    view.tick(now)
                except Exception as e:  # a closing tab must not stop playback for the others
                    print(f"priorlens: warning: playback: {e}", file=sys.stderr)
            if inspection is not None:
                memory.tick(inspection.evicted_bytes, now)  # what the caches dropped, back to the system
            time.sleep(0.02)

    variants = ", ".join(inspection.variants) if inspection else "none"
    arithmetic = f", backbone in {inspection.source.precision}" if inspection else ""
    print(
        f"priorlens inspector: {browser_url(host, server.get_port())}  ({len(opened)} logs, decoders: {variants}"
        f"{arithmetic})",
        flush=True,
    )
    if not block:
        threading.Thread(target=play_forever, daemon=True).start()
        if shared.prefetch is not None:  # the caller's stop() ends the prefetching too
            stop_server = server.stop
            server.stop = lambda: (shared.prefetch.stop(), stop_server())[-1]  # type: ignore[method-assign]
        return server
    try:
        play_forever()
    finally:
        if shared.prefetch is not None:
            shared.prefetch.stop()
        server.stop()
