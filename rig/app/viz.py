"""The campaign's Rerun recording: per run command, response, model and residual; the schedule.

Entities: ``runs/<run>/command``, ``runs/<run>/measured``, ``runs/<run>/model``,
``runs/<run>/residual`` on the ``time`` timeline (seconds into the record), and
``schedule/wn``, ``schedule/zeta``, ``schedule/K`` and ``schedule/T_eq`` on the
``line_speed_m_min`` timeline (a sequence in 0.1 m/min, Rerun's timelines are integers or
durations). One file per campaign, ``campaign.rrd``, written whole at the end; ``--spawn``
also streams to a viewer while the campaign runs.
"""

from __future__ import annotations

import contextlib
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from rig.app.run import RunResult
from rig.errors import RigError
from rig.io.storage import atomic_write_bytes

RRD_FILE = "campaign.rrd"
VIEWER_PORT = 9876
FLUSH_TIMEOUT_S = 10.0


class VizError(RigError):
    """The viewer cannot be started or the recording is missing."""


SPEED_TIMELINE = "line_speed_m_min"
SPEED_SCALE = 10  # 0.1 m/min steps on an integer timeline
_SERIES = {
    "command": ([120, 120, 120], "command"),
    "measured": ([31, 119, 180], "measured"),
    "model": ([255, 127, 14], "model"),
    "residual": ([214, 39, 40], "residual"),
}


def blueprint(run_names: list[str]) -> rrb.Blueprint:
    runs = [
        rrb.TimeSeriesView(origin=f"runs/{name}", name=name.replace("_", " ")) for name in run_names
    ]
    schedule = [
        rrb.TimeSeriesView(origin=f"schedule/{what}", name=label)
        for what, label in (
            ("wn", "wn rad/s vs line speed"),
            ("zeta", "zeta vs line speed"),
            ("K", "K vs line speed"),
            ("T_eq", "T_eq s vs line speed"),
        )
    ]
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Grid(*runs) if runs else rrb.Spatial2DView(), rrb.Vertical(*schedule)),
        collapse_panels=True,
    )


def viewer_executable() -> str:
    beside = Path(sys.executable).parent / "rerun"
    found = str(beside) if beside.exists() else shutil.which("rerun")
    if found is None:
        raise VizError("the Rerun viewer (rerun) is not installed in this environment")
    return found


def spawn_viewer(port: int = VIEWER_PORT, *args: str) -> str:
    """Start the viewer bound to loopback (its own default is every interface) and return
    the gRPC url to stream to."""
    cmd = [viewer_executable(), "--bind", "127.0.0.1", "--port", str(port), *args]
    subprocess.Popen(cmd, stdin=subprocess.DEVNULL, start_new_session=True)
    return f"rerun+http://127.0.0.1:{port}/proxy"


class CampaignRecording:
    """The campaign's recording, kept in memory and written whole by ``save``.

    Rerun's own file sink writes from a thread of its own: on a full disk it fails where
    nobody hears it and its clean-up can block the process at exit. In memory, the rig
    writes the bytes itself (atomically, so ``--resume`` replaces a recording only with a
    complete one) and a full disk is an ordinary error.
    """

    def __init__(
        self, folder: Path, campaign_id: str, run_names: list[str], spawn: bool = False
    ) -> None:
        self.path = folder / RRD_FILE
        self.rec = rr.RecordingStream("ramprig", recording_id=campaign_id)
        # Only our own timelines: the same campaign gives the same recording.
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        self._blueprint = blueprint(run_names)
        self._stream = self.rec.binary_stream()
        sinks: list[rr.BinaryStream | rr.GrpcSink] = [self._stream]
        if spawn:
            url = spawn_viewer()
            sinks.append(rr.GrpcSink(url=url))
        self.rec.set_sinks(*sinks, default_blueprint=self._blueprint)
        for name, (color, label) in _SERIES.items():
            for run in run_names:
                self.rec.log(
                    f"runs/{run}/{name}",
                    rr.SeriesLines(colors=[color], names=[label]),
                    static=True,
                )
        for what in ("wn", "zeta", "K", "T_eq"):
            self.rec.log(
                f"schedule/{what}", rr.SeriesPoints(names=[what], marker_sizes=[4]), static=True
            )

    def add_run(self, run: RunResult) -> None:
        t, u, y = run.record.t_s, run.record.u, run.record.y
        if t.size == 0:
            return
        name = run.folder.name
        times = rr.TimeColumn("time", duration=t)
        self.rec.send_columns(f"runs/{name}/command", [times], rr.Scalars.columns(scalars=u))
        self.rec.send_columns(f"runs/{name}/measured", [times], rr.Scalars.columns(scalars=y))
        if run.ident is not None:
            model = run.ident.model
            res = run.ident
            # ident's own samples from the ramp start (resampled if the timing jittered):
            # the model's response to the same command, offset added back, and the residual.
            fit_times = rr.TimeColumn("time", duration=res.facts.ramp_start_s + res.t_s)
            self.rec.send_columns(
                f"runs/{name}/model",
                [fit_times],
                rr.Scalars.columns(scalars=res.facts.y_offset + res.y_model),
            )
            self.rec.send_columns(
                f"runs/{name}/residual",
                [fit_times],
                rr.Scalars.columns(scalars=res.y - res.y_model),
            )
            self.rec.set_time(SPEED_TIMELINE, sequence=round(run.line_speed_m_min * SPEED_SCALE))
            for what, value in (
                ("wn", model.wn_rad_s),
                ("zeta", model.zeta),
                ("K", model.gain),
                ("T_eq", run.ident.t_eq_s),
            ):
                if value is not None and np.isfinite(value):
                    self.rec.log(f"schedule/{what}", rr.Scalars(value))

    def save(self) -> None:
        """Write ``campaign.rrd`` whole (``StorageError`` if it cannot be written)."""
        data = self._stream.read(flush=True, flush_timeout_sec=FLUSH_TIMEOUT_S) or b""
        atomic_write_bytes(self.path, data)

    def close(self) -> None:
        """Let go of the stream and any viewer connection; never blocks for long."""
        with contextlib.suppress(Exception):
            self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        with contextlib.suppress(Exception):
            self.rec.disconnect()
