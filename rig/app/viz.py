"""The campaign's Rerun recording: per run command, response, model, residual and the
saturated samples; beside them the schedule against line speed and the tables.

Entities: ``runs/<run>/command``, ``measured``, ``model``, ``residual`` and ``saturated``
(the measured samples in which a limit of the drive acted) on the ``time`` timeline (seconds
into the record). The schedule is static, so it shows whichever timeline is chosen:
``schedule/plot``, K, wn, zeta and T_eq against line speed in m/min with their 95 %
intervals (the report's figure), and ``schedule/table``, the schedule and the compensation
as the CLI prints them (the same T_eq, a_1/a_0 + Td). The default layout shows the runs and
the schedule together. One file per campaign, ``campaign.rrd``, written whole at the end;
``--spawn`` also streams to a live viewer while the campaign runs.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from rig.app import plots
from rig.app.compensation import Compensation
from rig.app.report import interval
from rig.app.rrd import RRD_FILE, VIEWER_PORT, WEB_VIEWER_PORT
from rig.app.run import RunResult
from rig.errors import RigError, StorageError, one_line
from rig.io.storage import atomic_write_bytes

FLUSH_TIMEOUT_S = 10.0
VIEWER_START_S = 2.0
"""A spawned viewer still running after this long has found its display."""


class VizError(RigError):
    """The viewer cannot be started or the recording is missing."""


_SERIES = {
    "command": plots.COLORS["command"],
    "measured": plots.COLORS["measured"],
    "model": plots.COLORS["model"],
    "residual": plots.COLORS["residual"],
}


def _rgb(hex_color: str) -> list[int]:
    return [int(hex_color[i : i + 2], 16) for i in (1, 3, 5)]


SCHEDULE_LAYOUTS = ("plot", "tables", "none")


def blueprint(run_names: list[str], schedule: str = "plot") -> rrb.Blueprint:
    """The runs in a grid, the schedule beside them: its plot over its tables; the tables
    alone when there is nothing to plot (no run identified), where the plot's panel would
    show only the viewer's "No data available"; nothing beside the runs when the recording
    gets no schedule (``report = false``)."""
    if schedule not in SCHEDULE_LAYOUTS:
        raise ValueError(f"schedule must be one of {', '.join(SCHEDULE_LAYOUTS)}, got {schedule!r}")
    runs = [
        rrb.TimeSeriesView(origin=f"runs/{name}", name=name.replace("_", " ")) for name in run_names
    ]
    table = rrb.TextDocumentView(origin="schedule/table", name="schedule and compensation")
    if not runs or schedule == "none":
        return rrb.Blueprint(rrb.Grid(*runs) if runs else table, collapse_panels=True)
    beside = table
    if schedule == "plot":
        plot = rrb.Spatial2DView(origin="schedule/plot", name="schedule against line speed m/min")
        beside = rrb.Vertical(plot, table, row_shares=[3, 2])
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Grid(*runs), beside, column_shares=[3, 2]), collapse_panels=True
    )


def viewer_executable() -> str:
    """Rerun's viewer binary itself where it is a plain file (``rerun_cli``'s on Linux), not
    the ``rerun`` script in front of it: the script runs it as a child and, stopped, dies
    alone, leaving a web viewer serving that nobody stops. ``RERUN_CLI_PATH`` first, as the
    script reads it."""
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        return override
    try:
        import rerun_cli

        binary = Path(rerun_cli.__file__).parent / "rerun"
        if binary.is_file() and os.access(binary, os.X_OK):
            return str(binary)
    except ImportError:
        pass
    beside = Path(sys.executable).parent / "rerun"
    found = str(beside) if beside.exists() else shutil.which("rerun")
    if found is None:
        raise VizError("the Rerun viewer (rerun) is not installed in this environment")
    return found


def require_display(what: str = "the Rerun viewer") -> None:
    """The native viewer needs a display; on a machine without one say so, in one line,
    before anything runs (Rerun's own failure is a window-system traceback)."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise VizError(
            f"no display here for {what} (DISPLAY and WAYLAND_DISPLAY are unset): "
            "rig view --web <campaign folder> serves the web viewer on 127.0.0.1 instead"
        )


def spawn_viewer(port: int = VIEWER_PORT, *args: str) -> str:
    """Start the viewer bound to loopback (its own default is every interface) and return
    the gRPC url to stream to."""
    cmd = [viewer_executable(), "--bind", "127.0.0.1", "--port", str(port), *args]
    subprocess.Popen(cmd, stdin=subprocess.DEVNULL, start_new_session=True)
    return f"rerun+http://127.0.0.1:{port}/proxy"


def web_viewer_command(rrd: Path, grpc_port: int, web_port: int) -> tuple[list[str], str]:
    """The command that serves ``rrd`` in Rerun's web viewer on 127.0.0.1, and the address
    to open in a browser."""
    cmd = [viewer_executable(), "--web-viewer", "--bind", "127.0.0.1", "--port", str(grpc_port),
           "--web-viewer-port", str(web_port), str(rrd)]  # fmt: skip
    proxy = f"rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"
    return cmd, f"http://127.0.0.1:{web_port}/?url={proxy}"


_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_LOG_LINE = re.compile(r"^\S+Z\s+(?P<level>ERROR|WARN|INFO|DEBUG|TRACE)\s+\S+:\s*(?P<text>.*)")
"""Rerun's log lines: '2026-12-17T06:50:17.154461Z  WARN rerun::commands::entrypoint: ...'."""


def viewer_error(output: str) -> str:
    """The viewer's reason, from what it printed before it exited: its error line ('error:
    ...' from its argument parser, 'Error: ...' from main), else its last ERROR or WARN log
    line, colour codes and log prefixes taken off; else its last line."""
    lines = [_ANSI.sub("", line).strip() for line in output.splitlines()]
    lines = [line for line in lines if line]
    if not lines:
        return "no message"
    for line in lines:
        if line.lower().startswith("error"):
            return line
    logged = [m for m in map(_LOG_LINE.match, lines) if m is not None]
    for level in ("ERROR", "WARN"):
        said = [m["text"] for m in logged if m["level"] == level]
        if said:
            return said[-1]
    return lines[-1]


class CampaignRecording:
    """The campaign's recording, kept in memory and written whole by ``save``.

    Rerun's own file sink writes from a thread of its own: on a full disk it fails where
    nobody hears it and its clean-up can block the process at exit. In memory, the rig
    writes the bytes itself (atomically, so ``--resume`` replaces a recording only with a
    complete one) and a full disk is an ordinary error. A live viewer (``spawn``) gets a
    stream of its own: a viewer that goes away costs the live view, never the file.
    """

    def __init__(
        self,
        folder: Path,
        campaign_id: str,
        run_names: list[str],
        spawn: bool = False,
        schedule: bool = True,
    ) -> None:
        """``schedule``: the recording will get the schedule (``show_schedule``)."""
        self.path = folder / RRD_FILE
        self._run_names = run_names
        self._layout = "plot" if schedule else "none"
        self._blueprint = blueprint(run_names, self._layout)
        self.rec = self._stream_for(campaign_id)
        self._stream = self.rec.binary_stream()
        # Active as well as default: a viewer opening the file otherwise lays it out by its
        # own heuristics first, and keeps that.
        self.rec.set_sinks(self._stream)
        self.rec.send_blueprint(self._blueprint, make_active=True, make_default=True)
        self.live: rr.RecordingStream | None = None
        self.live_problem: str | None = None
        if spawn:
            self.live = self._stream_for(campaign_id)
            self.live.set_sinks(rr.GrpcSink(url=spawn_viewer()))
            self.live.send_blueprint(self._blueprint, make_active=True, make_default=True)
        self._each(lambda rec: self._styles(rec, run_names))

    @staticmethod
    def _stream_for(campaign_id: str) -> rr.RecordingStream:
        rec = rr.RecordingStream("ramprig", recording_id=campaign_id)
        # Only our own timelines: the same campaign gives the same recording.
        rec.set_log_time_enabled(False)
        rec.set_log_tick_enabled(False)
        return rec

    def _each(self, log: Any) -> None:
        log(self.rec)
        if self.live is not None:
            try:
                log(self.live)
            except Exception as exc:  # the live viewer went away: the file goes on
                self.live_problem = f"the live viewer stopped: {one_line(exc)}"
                self._drop_live()

    @staticmethod
    def _styles(rec: rr.RecordingStream, run_names: list[str]) -> None:
        for run in run_names:
            for name, color in _SERIES.items():
                rec.log(f"runs/{run}/{name}", rr.SeriesLines(colors=[_rgb(color)], names=[name]),
                        static=True)  # fmt: skip
            rec.log(
                f"runs/{run}/saturated",
                rr.SeriesPoints(colors=[_rgb(plots.SATURATED_COLOR)], names=["saturated"],
                                markers=["cross"], marker_sizes=[3]),
                static=True,
            )  # fmt: skip

    def add_run(self, run: RunResult) -> None:
        self._each(lambda rec: _log_run(rec, run))

    def show_schedule(
        self, rows: list[dict[str, Any]], comp: Compensation, design_t_eq_s: float
    ) -> None:
        """The schedule's plot and tables, static: they show on any timeline."""
        with plots.quiet():
            image = plots.png(plots.schedule_figure(rows)) if plots.has_schedule(rows) else None
        table = _markdown(rows, comp, design_t_eq_s)
        layout = "plot" if image is not None else "tables"
        if layout != self._layout:  # the layout follows what there is to show
            self._layout = layout
            self._blueprint = blueprint(self._run_names, layout)
            self._each(lambda rec: rec.send_blueprint(self._blueprint, make_active=True,
                                                      make_default=True))  # fmt: skip

        def log(rec: rr.RecordingStream) -> None:
            if image is not None:
                rec.log("schedule/plot", rr.EncodedImage(contents=image, media_type="image/png"),
                        static=True)  # fmt: skip
            rec.log("schedule/table", rr.TextDocument(table, media_type=rr.MediaType.MARKDOWN),
                    static=True)  # fmt: skip

        self._each(log)

    def save(self) -> None:
        """Write ``campaign.rrd`` whole (``StorageError`` if it cannot be written)."""
        try:
            data = self._stream.read(flush=True, flush_timeout_sec=FLUSH_TIMEOUT_S) or b""
        except Exception as exc:
            raise StorageError(f"{self.path}: the recording could not be read out: "
                               f"{one_line(exc)}") from None  # fmt: skip
        atomic_write_bytes(self.path, data)

    def close(self) -> None:
        """Let go of the stream and any viewer connection; never blocks for long."""
        with contextlib.suppress(Exception):
            self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        with contextlib.suppress(Exception):
            self.rec.disconnect()
        self._drop_live()

    def _drop_live(self) -> None:
        live, self.live = self.live, None
        if live is not None:
            with contextlib.suppress(Exception):
                live.flush(timeout_sec=1.0)
            with contextlib.suppress(Exception):
                live.disconnect()


def _log_run(rec: rr.RecordingStream, run: RunResult) -> None:
    record = run.record
    t, u, y = record.t_s, record.u, record.y
    if t.size == 0:
        return
    name = run.folder.name
    times = rr.TimeColumn("time", duration=t)
    rec.send_columns(f"runs/{name}/command", [times], rr.Scalars.columns(scalars=u))
    rec.send_columns(f"runs/{name}/measured", [times], rr.Scalars.columns(scalars=y))
    if record.saturated is not None and record.saturated.any():
        flagged = record.saturated
        rec.send_columns(f"runs/{name}/saturated", [rr.TimeColumn("time", duration=t[flagged])],
                         rr.Scalars.columns(scalars=y[flagged]))  # fmt: skip
    res = run.ident
    if res is not None:
        # ident's own samples from the ramp start (resampled if the timing jittered): the
        # model's response to the same command, offset added back, and the residual.
        fit_times = rr.TimeColumn("time", duration=res.facts.ramp_start_s + res.t_s)
        rec.send_columns(f"runs/{name}/model", [fit_times],
                         rr.Scalars.columns(scalars=res.facts.y_offset + res.y_model))  # fmt: skip
        rec.send_columns(f"runs/{name}/residual", [fit_times],
                         rr.Scalars.columns(scalars=res.y - res.y_model))  # fmt: skip


def _markdown(rows: list[dict[str, Any]], comp: Compensation, design_t_eq_s: float) -> str:
    """The schedule and the compensation as two tables, with the CLI's figures."""
    lines = [
        "### Schedule",
        "| v_line m/min | status | ramp s | K | wn rad/s | zeta | T_eq ms | fit % | note |",
        "|---:|:---|---:|---:|---:|---:|---:|---:|:---|",
    ]
    for r in rows:
        status = r["status"] + (" rate-limited" if r.get("rate_limited") else "")
        if r["order"] is None:  # why, where its figures would be (as the report's table)
            reason = str(r.get("reason") or "").replace("|", "\\|")
            lines.append(f"| {r['line_speed_m_min']:g} | {status} | "
                         f"{r.get('ramp_time_s') or 0:.3g} | | | | | | {reason} |")  # fmt: skip
            continue
        t_eq_std = 1e3 * r["t_eq_std_s"] if r.get("t_eq_std_s") else None
        lines.append(
            f"| {r['line_speed_m_min']:g} | {status} | {r.get('ramp_time_s') or 0:.3g} | "
            f"{_pm(r['gain'], r.get('gain_std'), 4)} | "
            f"{_pm(r['wn_rad_s'], r.get('wn_std_rad_s'), 3)} | "
            f"{_pm(r['zeta'], r.get('zeta_std'), 3)} | {_pm(1e3 * r['t_eq_s'], t_eq_std, 1)} | "
            f"{r['fit_percent']:.2f} | |"
        )
    lines += [
        "",
        f"± 95 %. T_eq = a_1/a_0 + Td; T_eq_design {1e3 * design_t_eq_s:.1f} ms.",
        "",
        "### Compensation for the cut controller",
        "| v_line m/min | advance ms | 1/K | after mm | before mm | |",
        "|---:|---:|---:|---:|---:|:---|",
    ]
    for c in comp.rows:
        if not c.usable or c.advance_s is None:
            lines.append(f"| {c.line_speed_m_min:g} | | | | | {c.note} |")
            continue
        advance = _pm(1e3 * c.advance_s, 1e3 * (c.t_eq_ci95_s or 0) / 1.96, 1)
        lines.append(
            f"| {c.line_speed_m_min:g} | {advance} | {c.setpoint_factor:.4f} | "
            f"{c.residual_mm:.2f} | {c.design_lag_mm:.2f} | {c.note} |"
        )
    lines += [
        "",
        f"advance = T_eq - feedback delay ({1e3 * comp.feedback_delay_s:.1f} ms); command "
        "v_line/60 x 1/K. after: the offset at the cut the intervals leave; before: the "
        "design lag's. Between speeds: " + comp.rule + ".",
    ]
    return "\n".join(lines) + "\n"


def _pm(value: float, std: float | None, digits: int) -> str:
    return interval(value, std, digits, " ± ")


def serve_web(rrd: Path, grpc_port: int = VIEWER_PORT, web_port: int = WEB_VIEWER_PORT) -> int:
    """Serve ``rrd`` in Rerun's web viewer on 127.0.0.1 until Ctrl-C (or SIGTERM, SIGHUP):
    exit 0. The viewer runs in a session of its own and is stopped with everything it
    started, however this ends."""
    for port, what, option in ((web_port, "web", "--port"), (grpc_port, "data", "--grpc-port")):
        # Rerun 0.41 does not always exit on a taken port: its web server failed and it went
        # on loading at full CPU, serving nothing.
        if not _port_free(port):
            raise VizError(f"port {port} on 127.0.0.1 (the viewer's {what} port) is in use by "
                           f"another program: {option} chooses another")  # fmt: skip
    cmd, url = web_viewer_command(rrd, grpc_port, web_port)
    with tempfile.TemporaryFile("w+") as log:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=log,
                                start_new_session=True)  # fmt: skip
        try:
            try:
                time.sleep(VIEWER_START_S)
                if proc.poll() is not None:
                    log.seek(0)
                    raise VizError(
                        f"the web viewer did not start (web port {web_port}, data port "
                        f"{grpc_port}: --port, --grpc-port): {viewer_error(log.read())}"
                    )
                print(f"Rerun's web viewer for {rrd}: open {url} on this machine (Ctrl-C "
                      "stops it)", flush=True)  # fmt: skip
                code = proc.wait()
            except KeyboardInterrupt:  # Ctrl-C, SIGTERM, SIGHUP: how it is meant to end
                print("the web viewer stopped", file=sys.stderr)
                return 0
            if code != 0:
                log.seek(0)
                raise VizError(f"the web viewer stopped (exit {code}): {viewer_error(log.read())}")
            return 0
        finally:
            _stop_session(proc)


def _port_free(port: int) -> bool:
    with socket.socket() as probe:
        # As a server binds: a port that only has connections closing (TIME_WAIT) is free.
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _stop_session(proc: subprocess.Popen) -> None:
    """SIGTERM to the viewer's whole session, SIGKILL after 5 s."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=5)
