"""Where a recording goes: .rrd files, a spawned viewer, a viewer at an address; with its blueprint."""

from __future__ import annotations

import logging
import re
from pathlib import Path

import rerun as rr

log = logging.getLogger("jaxview.viz")

DEFAULT_PORT = 9876  # rerun's viewer port


def grpc_url(address: str | int) -> str:
    """A rerun viewer's gRPC proxy URL from ``PORT``, ``HOST:PORT`` or a full ``rerun+http://...`` URL."""
    text = str(address).strip()
    if text.startswith(("rerun://", "rerun+http://", "rerun+https://")):
        return text
    if re.fullmatch(r"\d{1,5}", text):
        return f"rerun+http://127.0.0.1:{text}/proxy"
    if re.fullmatch(r"[\w.\-]+:\d{1,5}|\[[0-9a-fA-F:]+\]:\d{1,5}", text):
        return f"rerun+http://{text}/proxy"
    raise ValueError(f"--connect: {address!r} is not PORT, HOST:PORT or a rerun+http://HOST:PORT/proxy URL")


def recording(
    path: str | Path | None = None,
    spawn: bool = False,
    app: str = "jaxview",
    *,
    save: str | Path | list | tuple | None = None,
    connect: str | int | None = None,
    blueprint=None,
    port: int = DEFAULT_PORT,
) -> rr.RecordingStream:
    """A recording stream with every sink asked for, all at once (rerun sends to each):

    ``path`` and ``save`` (one path or several): .rrd files; ``spawn``: start a native viewer on
    ``port`` and stream to it; ``connect``: stream to a running viewer (`grpc_url` forms).
    ``blueprint`` (e.g. `operator_blueprint()`) is each sink's default layout, saved in the files.
    With no sink the stream buffers in memory until one is set."""
    rec = rr.RecordingStream(app)
    files = [path] if path is not None else []
    files += [save] if isinstance(save, (str, Path)) else list(save or ())
    sinks = []
    for f in files:
        Path(f).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(f)))
    if spawn:
        rr.spawn(port=port, connect=False, recording=rec)
        sinks.append(rr.GrpcSink(grpc_url(port)))
    if connect is not None:
        url = grpc_url(connect)
        if not (spawn and url == grpc_url(port)):
            sinks.append(rr.GrpcSink(url))
    if sinks:
        rec.set_sinks(*sinks, default_blueprint=blueprint)
    return rec


def flush(rec: rr.RecordingStream) -> None:
    """Send everything logged so far to every sink. A live viewer that cannot be reached (gone, or
    never there) is reported as a warning: the .rrd files are written all the same."""
    try:
        rec.flush()
    except RuntimeError as exc:  # rerun's gRPC client gives up after a few seconds
        log.warning("rerun: %s (the recording's files are complete)", exc)


def close(rec: rr.RecordingStream) -> None:
    """`flush` and disconnect every sink (files are complete afterwards)."""
    flush(rec)
    rec.disconnect()
