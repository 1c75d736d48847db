"""Opening a rerun sink: a new recording stream, and where it goes — an ``.rrd`` file, a
spawned native viewer, or a gRPC server with the web viewer."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import rerun as rr

from sensors.errors import ConfigError
from viz.blueprint import build_blueprint

if TYPE_CHECKING:
    from viz.rerun.sink import RerunSink

log = logging.getLogger(__name__)

APP_ID = "diktiometric"

VIEWER_PORT = 9876  # where a spawned viewer listens (rerun's default)
FLUSH_TIMEOUT_S = 60.0


def _port_open(host: str, port: int, timeout_s: float = 2.0) -> bool:
    import socket

    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


@dataclass(frozen=True)
class ServeInfo:
    grpc_url: str
    web_url: str


def new_recording(app_id: str = APP_ID, recording_id: str | None = None) -> rr.RecordingStream:
    """A recording stream that is not the process-global default (library code passes it)."""
    return rr.RecordingStream(app_id, recording_id=recording_id, make_default=False)


def open_rerun_sink(
    *,
    rrd: str | Path | None = None,
    viewer: bool = False,
    serve: bool = False,
    grpc_port: int | None = None,
    web_port: int | None = None,
    recording: rr.RecordingStream | None = None,
    occupancy: bool = True,
    flush_every: int = 256,
    max_latency_s: float = 0.5,
    background: bool = False,
) -> tuple[RerunSink, ServeInfo | None]:
    """A rerun sink writing to exactly one of: an ``.rrd`` file, a spawned native viewer, or a
    gRPC server with the web viewer (for a browser, also on another machine: the servers
    listen on every interface). Returns the sink and, when serving, the URLs."""
    if sum([rrd is not None, viewer, serve]) != 1:
        raise ConfigError("rerun sink: choose exactly one of --rrd FILE, --viewer, --serve")
    rec = recording or new_recording()
    blueprint = build_blueprint(occupancy=occupancy)
    info = None
    if rrd is not None:
        Path(rrd).parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(rrd), default_blueprint=blueprint)
    elif viewer:
        import shutil
        import sys

        import rerun.sinks

        # the viewer ships beside this Python (the rerun-sdk wheel's CLI), found even when
        # that folder is not on PATH
        beside = Path(sys.executable).with_name("rerun")
        exe = str(beside) if beside.exists() else shutil.which("rerun")
        try:
            rerun.sinks.spawn(executable_path=exe, default_blueprint=blueprint, recording=rec)
        except RuntimeError as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ConfigError(
                f"cannot spawn the rerun viewer ({first}); use --rrd FILE or --serve instead"
            ) from exc
        # a viewer that cannot open a window (no display) exits at once: say so rather than
        # stream into nothing and wait for it at the end
        if not _port_open("127.0.0.1", VIEWER_PORT):
            raise ConfigError(
                "the rerun viewer did not start (no display?); use --rrd FILE or --serve instead"
            )
    else:
        grpc_url = rec.serve_grpc(grpc_port=grpc_port, default_blueprint=blueprint)
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=grpc_url)
        port = web_port if web_port is not None else 9090
        info = ServeInfo(grpc_url=grpc_url, web_url=f"http://localhost:{port}/?url={grpc_url}")
        log.warning("web viewer at %s", info.web_url)
    from viz.rerun.sink import RerunSink

    sink = RerunSink(
        rec, flush_every=flush_every, max_latency_s=max_latency_s, background=background
    )
    return sink, info


__all__ = ["APP_ID", "FLUSH_TIMEOUT_S", "ServeInfo", "new_recording", "open_rerun_sink"]
