"""Where a dsviz recording goes: a file, a running viewer, or a spawned one; and the recording id
that keeps a resumed run in one recording."""
from __future__ import annotations

import os
import shutil
import socket
import sys
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Tuple
from urllib.parse import urlparse

# Rerun's Rust side reports a failed connection many times over; we say it once ourselves.
os.environ.setdefault("RUST_LOG", "warn,re_grpc_client=off,re_sdk=off,re_sdk_comms=off,re_log_encoding=off")

APP_ID = "dsviz"


@dataclass
class Sink:
    kind: str                      # save | connect | spawn
    target: Optional[str] = None   # file path (save) or URL (connect)

    def describe(self) -> str:
        return {"save": f"file {self.target}", "connect": f"viewer at {self.target}",
                "spawn": "a native viewer"}[self.kind]


def run_recording(run_dir) -> Tuple[Path, str]:
    """The file a run folder's next training session records into, and the run's recording id.

    One run is one Rerun recording, however often it is resumed: the first session writes
    RUN/recording.rrd, each resumed one its own RUN/recording.partN.rrd (an .rrd file cannot be
    appended to), all under the recording id kept in RUN/rerun_recording_id. Rerun merges files
    that share a recording id, so `rerun RUN/recording*.rrd` shows the whole run on one timeline."""
    run_dir = Path(run_dir)
    id_file = run_dir / "rerun_recording_id"
    if id_file.is_file():
        rid = id_file.read_text().strip()
    else:
        rid = str(uuid.uuid4())
        run_dir.mkdir(parents=True, exist_ok=True)
        tmp = id_file.with_name(id_file.name + ".tmp")
        tmp.write_text(rid + "\n")
        os.replace(tmp, id_file)
    path, n = run_dir / "recording.rrd", 2
    while path.exists():
        path, n = run_dir / f"recording.part{n}.rrd", n + 1
    return path, rid


def normalise_url(url: str) -> str:
    """'host:port' -> 'rerun+http://host:port/proxy'; full URLs unchanged."""
    if "://" not in url:
        url = f"rerun+http://{url}/proxy"
    return url


def rerun_command() -> str:
    """How to call the viewer from a shell: `rerun`, or the one next to this Python if not on PATH."""
    if shutil.which("rerun"):
        return "rerun"
    local = Path(sys.executable).parent / "rerun"
    return str(local) if local.exists() else "rerun"


def _check_listening(url: str, timeout: float = 1.0) -> None:
    """Raises ConnectionError when nothing accepts TCP connections at the URL's host:port (Rerun
    itself would block for seconds and then drop everything)."""
    u = urlparse(url.replace("rerun+", "", 1))
    host, port = u.hostname or "127.0.0.1", u.port or 9876
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as e:
        raise ConnectionError(f"nothing listens at {url} ({e.strerror or e})") from None


def open_recording(sink: Sink, blueprint=None, recording_id: Optional[str] = None):
    """A new rr.RecordingStream (application id 'dsviz', not the global one) attached to the sink.
    Raises OSError/ConnectionError/RuntimeError with a one-line reason when the sink is unusable."""
    import rerun as rr

    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    if sink.kind == "save":
        path = Path(sink.target)
        if path.is_dir():
            raise IsADirectoryError(f"--rerun-save {path} is a folder; give a file name ending in .rrd")
        path.parent.mkdir(parents=True, exist_ok=True)
        rec.save(path, default_blueprint=blueprint)
    elif sink.kind == "connect":
        _check_listening(sink.target)
        rec.connect_grpc(sink.target, default_blueprint=blueprint)
    elif sink.kind == "spawn":
        viewer_dir = Path(sys.executable).parent  # rr.spawn looks for `rerun` on PATH only
        if shutil.which("rerun") is None and (viewer_dir / "rerun").exists():
            os.environ["PATH"] = f"{viewer_dir}{os.pathsep}{os.environ.get('PATH', '')}"
        rec.spawn(default_blueprint=blueprint)
    else:
        raise ValueError(f"unknown Rerun sink {sink.kind!r}")
    return rec
