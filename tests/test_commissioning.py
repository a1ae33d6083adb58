"""What a campaign hands the line: saturation flagged, ramps lengthened until the drive stays
linear, the cut controller's compensation, and the cut it gives on the simulated saw."""

from __future__ import annotations

import contextlib
import json
import os
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import DEFAULT_PLANT, bench

from rig.app.campaign import resume_campaign, run_campaign
from rig.app.compensation import (
    COMPENSATION_CSV,
    Compensation,
    CompensationRow,
    NotCoveredError,
    compensation,
)
from rig.app.config import CampaignConfig
from rig.app.cutcycle import CutSetting, cut_cycle, design_setting, offset_at_cut
from rig.cli import main
from rig.io.recordfile import read_run_record

PLANT = tomllib.loads(DEFAULT_PLANT.read_text())
# The pump's slew limit as the carriage feels it: swash plate rate x full flow / piston area.
SLEW_LIMIT_M_S2 = (
    PLANT["pump"]["slew_rate_limit_per_s"]
    * PLANT["pump"]["displacement_m3_rev"]
    * PLANT["pump"]["speed_rpm"]
    / 60.0
    / PLANT["cylinder"]["piston_area_m2"]
)


@pytest.fixture(scope="module")
def auto_campaign(tmp_path_factory: pytest.TempPathFactory):
    """60 and 90 m/min with the default 0.35 s ramp and auto_ramp: 90 m/min saturates."""
    out = tmp_path_factory.mktemp("auto")
    cfg = bench(line_speeds_m_min=(60.0, 90.0), auto_ramp=True, report=True)
    return run_campaign(cfg, out, progress=None)


def test_a_saturated_run_is_flagged_everywhere(tmp_path: Path, capsys) -> None:
    """Without auto_ramp the 90 m/min run keeps its ramp; its saturation is in the record,
    result.json, the summary and the printed table, and its model is not used."""
    cfg = tmp_path / "bench.toml"
    cfg.write_text(
        f'[bus]\ninterface = "virtual"\nchannel = "sat_{tmp_path.name}"\n'
        f'[plant]\npath = "{DEFAULT_PLANT}"\n[campaign]\nline_speeds_m_min = [90.0]\n'
    )
    assert main(["campaign", str(cfg), "--out", str(tmp_path), "--name", "c", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "ok*" in out and "--auto-ramp" in out and "rate-limited" in out
    run = tmp_path / "c" / "01_90mpm"
    doc = json.loads((run / "result.json").read_text())
    record = read_run_record(run / "record.csv")
    assert record.saturated is not None
    assert doc["saturation"]["samples"] == record.saturated_samples > 10
    assert any("rate-limited" in w for w in doc["identification"]["warnings"])
    row = json.loads((tmp_path / "c" / "summary.json").read_text())["runs"][0]
    assert row["rate_limited"] and row["saturated_samples"] == record.saturated_samples
    comp = json.loads((tmp_path / "c" / "compensation.json").read_text())
    assert comp["speeds"][0]["usable"] is False


def test_a_run_stopped_for_a_fault_is_not_sent_to_auto_ramp(tmp_path: Path, capsys) -> None:
    """Its pump stopped mid-hold: the record saturates as the oil brakes the carriage, but
    the run is aborted with no model, which a longer ramp would not change (auto-ramp runs
    only an identified run again). Neither the console, the summary nor report.html calls it
    rate-limited or sends the user to --auto-ramp; the saturation itself stays in the
    record and the summary's count."""
    plant = tmp_path / "plant.toml"
    plant.write_text(DEFAULT_PLANT.read_text() + "\n[faults]\npump_lost_at_s = 1.2\n")
    cfg = tmp_path / "bench.toml"
    cfg.write_text(
        f'[bus]\ninterface = "virtual"\nchannel = "pump_{tmp_path.name}"\n'
        f'[plant]\npath = "{plant}"\n[campaign]\nline_speeds_m_min = [30.0]\n'
    )
    assert main(["campaign", str(cfg), "--out", str(tmp_path), "--name", "c", "--quiet",
                 "--no-history"]) == 1  # fmt: skip
    out = capsys.readouterr().out
    assert "30 m/min: underspeed" in out and "  aborted  " in out  # no "aborted*"
    assert "--auto-ramp" not in out
    row = json.loads((tmp_path / "c" / "summary.json").read_text())["runs"][0]
    assert row["status"] == "aborted" and row["saturated_samples"] > 0
    assert not row["rate_limited"]
    html = (tmp_path / "c" / "report.html").read_text()
    assert "--auto-ramp" not in html and "aborted (rate-limited)" not in html
    assert "the model describes" not in html  # its saturation, without a model to warn of
    # Made again from the folder, the page is the same: why the campaign stopped included
    # (its summary's; the runs alone tell only that one stopped).
    assert "The campaign stopped early: the drive&#x27;s rest was not confirmed" in html
    (tmp_path / "c" / "report.html").unlink()
    assert main(["report", str(tmp_path / "c")]) == 0
    again = (tmp_path / "c" / "report.html").read_text()
    assert [line for line in again.splitlines() if "report made" not in line] == [
        line for line in html.splitlines() if "report made" not in line
    ]


def test_auto_ramp_lengthens_the_ramp_until_linear(auto_campaign) -> None:
    run60, run90 = auto_campaign.runs
    assert run60.auto_ramp is not None and len(run60.auto_ramp.tries) == 1
    auto = run90.auto_ramp
    assert auto is not None and auto.linear and len(auto.tries) >= 2
    assert run90.saturation is None and run90.outcome.status == "ok"
    first = auto.tries[0]
    assert first.ramp_time_s == pytest.approx(0.35) and first.saturated_samples > 10
    aside = auto_campaign.folder / str(first.folder)
    assert (aside / "result.json").exists() and aside.name.endswith(".saturated-1")
    # The measured rate limit brackets the pump's slew limit as the carriage feels it, and
    # the carriage's peak acceleration while saturated is that limit.
    limit = auto.rate_limit()
    assert limit is not None
    assert limit["linear_up_to_m_s2"] < SLEW_LIMIT_M_S2 < limit["saturated_from_m_s2"]
    assert limit["peak_acceleration_m_s2"] == pytest.approx(SLEW_LIMIT_M_S2, rel=0.1)
    doc = json.loads((run90.folder / "result.json").read_text())
    assert (
        doc["auto_ramp"]["linear"] and doc["profile"]["ramp_time_s"] == auto.tries[-1].ramp_time_s
    )
    # A linear 90 m/min model: close to the small-signal 60 m/min one (the saturated
    # first try had wn 7.9 rad/s).
    assert run90.ident is not None and run60.ident is not None
    assert run90.ident.model.wn_rad_s == pytest.approx(run60.ident.model.wn_rad_s, rel=0.05)


def test_resume_keeps_the_auto_ramp_record(auto_campaign) -> None:
    again = resume_campaign(auto_campaign.folder, progress=None)
    assert [r["ramp_runs"] for r in again.rows] == [r["ramp_runs"] for r in auto_campaign.rows]
    assert again.rows[1]["rate_limit_saturated_m_s2"] == pytest.approx(0.35**-1 * 1.5)


def test_auto_ramp_stops_where_a_longer_ramp_cannot_help(tmp_path: Path) -> None:
    """Beyond the pump's full flow (1.5625 m/s) the stroke limit holds at the speed: no
    ramp relieves it; and a bounded number of tries is respected."""
    result = run_campaign(bench(line_speeds_m_min=(95.0,), auto_ramp=True), tmp_path, progress=None)
    auto = result.runs[0].auto_ramp
    assert auto is not None and not auto.linear and len(auto.tries) == 1
    assert "while holding" in str(auto.stopped)
    capped = run_campaign(
        bench(line_speeds_m_min=(90.0,), auto_ramp=True, auto_ramp_tries=1), tmp_path,
        progress=None,
    )  # fmt: skip
    auto = capped.runs[0].auto_ramp
    assert auto is not None and len(auto.tries) == 1 and "auto_ramp_tries" in str(auto.stopped)


def test_ramp_time_auto_is_auto_ramp() -> None:
    cfg = CampaignConfig(ramp_time_s="auto")
    assert cfg.auto_ramp and cfg.ramp_time_s == pytest.approx(0.35)


def test_offset_at_cut_on_a_carriage_that_follows_its_command_late() -> None:
    """A carriage that follows K x its command exactly D late: with advance D and the setpoint
    v/K the cut is on the mark; with no advance the carriage is v D behind."""
    dt, v, gain, delay_steps = 0.005, 1.0, 0.97, 26
    t = np.arange(0, 3.0, dt)
    command = np.where(t > 0.2, np.minimum((t - 0.2) / 0.35, 1.0), 0.0) * v / gain
    velocity = gain * np.concatenate((np.zeros(delay_steps), command[:-delay_steps]))
    position = 2.0 + np.concatenate(([0.0], np.cumsum(velocity[1:] * dt)))
    delay = delay_steps * dt
    assert offset_at_cut(t, position, command, v, delay, 1.8) == pytest.approx(0, abs=1e-12)
    assert offset_at_cut(t, position, command, v, 0.0, 1.8) == pytest.approx(-v * delay, rel=1e-9)


def _row(v: float, t_eq: float, gain: float, usable: bool = True) -> CompensationRow:
    return CompensationRow(v, usable, "measured", t_eq, 1e-3, t_eq, gain, 1e-3, 1 / gain)


def test_between_speeds_the_rule_is_linear_in_one_over_v() -> None:
    """K = 1 - b - a/v (losses a + b v): exact at any speed between two measured ones."""

    def k(v: float) -> float:
        return 1 - 0.01 - 0.3 / v

    comp = Compensation((_row(10.0, 0.14, k(10.0)), _row(40.0, 0.13, k(40.0))), 0.11, 0.0)
    assert comp.at(20.0).gain == pytest.approx(k(20.0), rel=1e-12)
    assert comp.at(40.0).gain == k(40.0)
    for outside in (5.0, 50.0):
        with pytest.raises(NotCoveredError, match="outside"):
            comp.at(outside)
    limited = Compensation((_row(10.0, 0.14, 0.97), _row(40.0, 0.2, 0.9, usable=False)), 0.11, 0)
    with pytest.raises(NotCoveredError, match="not usable"):
        limited.at(20.0)


def test_a_long_note_wraps_in_its_column_and_the_figures_keep_theirs() -> None:
    """An aborted run's whole reason is its row's note: in the plain text a pipe or a file
    gets, it wraps in its column, where rich used to cut the headers to 'adva...' and 'a...'
    to fit it."""
    from rig.app.compensation import compensation_view
    from rig.app.console import to_text

    reason = ("the drive reported emergency 0x5000 (detail 0) before the run and has not "
              "reset it (EMCY 0x0000); not enabled")  # fmt: skip
    rows = [
        {"line_speed_m_min": 30.0, "status": "ok", "t_eq_s": 0.131, "t_eq_std_s": 1e-4,
         "gain": 0.98, "gain_std": 2e-4, "rate_limited": False},
        {"line_speed_m_min": 60.0, "status": "aborted", "reason": reason, "t_eq_s": None,
         "gain": None},
    ]  # fmt: skip
    text = to_text(compensation_view(compensation(rows, 0.1116, 0.002)))
    header = next(line for line in text.splitlines() if line.startswith("v_line"))
    assert header.split() == ["v_line", "m/min", "advance", "ms", "1/K", "after", "mm", "after",
                              "mm/s", "before", "mm", "before", "mm/s", "note"]  # fmt: skip
    assert "\u2026" not in text and "129.0 +-0.2" in text
    assert f"not identified ({reason})" in " ".join(text.split())
    title = " ".join(text.split("\nv_line")[0].split())
    assert title == ("compensation for the cut controller (feedback delay 2.0 ms, left out of "
                     "the advance)")  # fmt: skip
    # A real drive's config without its delay: the advance keeps it, and the title says so
    # alone (not also "left out of the advance").
    from rig.app.compensation import DELAY_NOT_GIVEN

    text = to_text(compensation_view(compensation(rows, 0.1116, 0.0, DELAY_NOT_GIVEN)))
    assert " ".join(text.split("\nv_line")[0].split()) == (
        "compensation for the cut controller (feedback delay not given "
        "(campaign.feedback_delay_s): the advance includes it)"
    )


def test_compensation_from_summary_rows() -> None:
    rows = [
        {"line_speed_m_min": 30.0, "status": "ok", "t_eq_s": 0.131, "t_eq_std_s": 1e-4,
         "gain": 0.98, "gain_std": 2e-4, "rate_limited": False},
        {"line_speed_m_min": 90.0, "status": "ok", "t_eq_s": 0.189, "t_eq_std_s": 1e-4,
         "gain": 0.98, "gain_std": 2e-4, "rate_limited": True},
        {"line_speed_m_min": 120.0, "status": "failed", "reason": "not settled",
         "t_eq_s": None, "gain": None},
    ]  # fmt: skip
    comp = compensation(rows, design_t_eq_s=0.1116, feedback_delay_s=0.002)
    ok, limited, failed = comp.rows
    assert ok.usable and ok.advance_s == pytest.approx(0.129)
    assert ok.residual_mm == pytest.approx(1e3 * 0.5 * 1.96e-4)
    assert ok.design_lag_mm == pytest.approx(1e3 * 0.5 * (0.129 - 0.1116))
    assert not limited.usable and limited.advance_s is None and "rate-limited" in limited.note
    assert not failed.usable and "not settled" in failed.note


def test_the_cut_with_the_identified_compensation(tmp_path: Path) -> None:
    """The issue's goal on two speeds: |offset| <= 0.5 mm with the campaign's compensation,
    where the design's setting leaves several mm."""
    speeds = (15.0, 60.0)
    cfg = bench(line_speeds_m_min=speeds)
    result = run_campaign(cfg, tmp_path / "campaign", progress=None)
    assert (result.folder / COMPENSATION_CSV).exists()
    comp = result.compensation
    assert comp is not None and comp.feedback_delay_s == pytest.approx(0.002)
    for i, v in enumerate(speeds, start=1):
        row = comp.at(v)
        assert row.advance_s is not None and row.setpoint_factor is not None
        identified = CutSetting("identified", row.advance_s, row.setpoint_factor)
        after = cut_cycle(cfg, v, identified, tmp_path / f"after_{v:g}", run_index=i)
        before = cut_cycle(cfg, v, design_setting(cfg), tmp_path / f"before_{v:g}", run_index=i)
        assert abs(after.offset_mm) <= 0.5, (v, after)
        assert before.offset_mm < -5.0 and abs(before.offset_mm) > 20 * abs(after.offset_mm)


def test_the_report_is_self_contained_and_rebuilt_from_the_folder(
    auto_campaign, capsys, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = auto_campaign.folder
    page = (folder / "report.html").read_text(encoding="utf-8")
    assert page.count("<svg") == 2 + len(auto_campaign.runs)  # schedule, cut, one per run
    # Nothing fetched from elsewhere: no scripts, no links, no external images.
    assert "<script" not in page and "<img" not in page and "src=" not in page
    assert not re.findall(r'href="(?!#)', page)  # only the SVGs' references to themselves
    for row in auto_campaign.rows:
        assert f"{1e3 * row['t_eq_s']:.1f} ± " in page  # the table's T_eq
    assert "auto-ramp" in page and "saturated-1" in page
    assert "DBC drive.dbc; feedback measured at the end of each cycle" in page  # how it was read
    (folder / "report.html").unlink()
    assert main(["report", str(folder)]) == 0
    again = (folder / "report.html").read_text(encoding="utf-8")
    strip = "report made"
    assert [line for line in again.splitlines() if strip not in line] == [
        line for line in page.splitlines() if strip not in line
    ]
    capsys.readouterr()
    assert main(["report", str(folder / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1


def test_no_display_is_one_line_before_anything_runs(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "campaign.rrd").write_bytes(b"")
    assert main(["view", str(tmp_path / "c")]) == 2
    assert "rig view --web" in capsys.readouterr().err
    out = tmp_path / "out"
    assert main(["campaign", "--spawn", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--spawn" in err and not out.exists()


def test_viewing_an_unfinished_campaign_says_how_to_finish_it(tmp_path: Path, capsys) -> None:
    """A campaign stopped or killed before its end has no recording yet (it is written at
    the end): the one line says so and names the resume, not only "no recording here"."""
    folder = tmp_path / "c"
    folder.mkdir()
    (folder / "campaign.json").write_text("{}")
    for args in (["view", str(folder)], ["view", str(folder), "--web"]):
        assert main(args) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"rig campaign --resume {folder}" in err, err
    (folder / "summary.json").write_text("{}")  # finished, and its recording lost
    assert main(["view", str(folder), "--web"]) == 2
    assert "no recording here" in capsys.readouterr().err


def test_the_web_viewer_is_bound_to_loopback() -> None:
    from rig.app.viz import web_viewer_command

    cmd, url = web_viewer_command(Path("c.rrd"), 9876, 9090)
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1" and "--web-viewer" in cmd
    assert url.startswith("http://127.0.0.1:9090/") and "127.0.0.1%3A9876" in url


def test_a_campaign_with_no_model_has_no_empty_plots(tmp_path: Path) -> None:
    """Every run aborted by a drive emergency: the report says there is no schedule instead
    of four empty axes (nor an empty image in the recording), each run's reason reads across
    the model's columns (and in the recording's table), and each run's plot is the response
    alone, without an empty residual panel. A campaign with models keeps both (the test
    above)."""
    from rerun.chunk import RrdReader

    plant = tmp_path / "emergency.toml"
    plant.write_text(DEFAULT_PLANT.read_text() + "\n[faults]\nemergency_at_s = 1.2\n")
    result = run_campaign(bench(plant, line_speeds_m_min=(15.0, 30.0), report=True), tmp_path,
                          name="c", progress=None)  # fmt: skip
    assert [r.outcome.status for r in result.runs] == ["aborted", "aborted"]
    page = (result.folder / "report.html").read_text(encoding="utf-8")
    assert "No run was identified: no schedule to plot." in page
    assert page.count("<svg") == len(result.runs)  # no schedule, no cut figure
    for svg in re.findall(r"<svg.*?</svg>", page, flags=re.S):
        assert len(re.findall(r'<g id="axes_\d+"', svg)) == 1  # the response, no residual
    reason = result.runs[0].outcome.reason
    assert f'<td colspan="8">{reason}</td>' in page  # n .. dL mm
    store = RrdReader(str(result.folder / "campaign.rrd")).store()
    chunks = {chunk.entity_path: chunk for chunk in store.stream()}
    assert "/schedule/table" in chunks and "/schedule/plot" not in chunks
    table = chunks["/schedule/table"].to_record_batch().column("TextDocument:text")
    text = table.to_pylist()[0][0]
    for run in result.runs:  # each run's reason in its row, with its ramp
        row = f"| {run.line_speed_m_min:g} | aborted | 0.35 | | | | | | {run.outcome.reason} |"
        assert row in text, text


def _small_recording(path: Path) -> Path:
    import rerun as rr

    rec = rr.RecordingStream("ramprig-test")
    stream = rec.binary_stream()
    rec.log("x", rr.Scalars(1.0))
    rec.flush()
    path.write_bytes(stream.read())
    return path


def _free_ports(n: int) -> list[int]:
    import socket

    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def test_a_taken_viewer_port_is_one_line_and_starts_nothing(tmp_path: Path, capsys,
                                                            monkeypatch) -> None:  # fmt: skip
    """A port another program holds, web or data: one line naming it and the option that
    changes it, and no viewer started (Rerun 0.41, given a taken web port, at times did not
    exit but loaded on at full CPU). Ports outside 1..65535, or the same port twice, are
    refused by the parser."""
    import socket
    import subprocess

    _small_recording(tmp_path / "campaign.rrd")
    for bad in (["--port", "99999"], ["--grpc-port", "0"], ["--port", "x"],
                ["--port", "9100", "--grpc-port", "9100"]):  # fmt: skip
        assert main(["view", str(tmp_path), "--web", *bad]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "port" in err, err

    def no_viewer(*args, **kwargs):
        raise AssertionError("a viewer was started")

    monkeypatch.setattr(subprocess, "Popen", no_viewer)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        (other,) = _free_ports(1)
        for option, web, data in (("--port", port, other), ("--grpc-port", other, port)):
            args = ["view", str(tmp_path), "--web", "--port", str(web), "--grpc-port", str(data)]
            assert main(args) == 2
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and f"port {port} " in err and option in err, err


def _processes_naming(text: str) -> list[int]:
    found = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            if text.encode() in cmdline.read_bytes():
                found.append(int(cmdline.parent.name))
        except OSError:
            pass
    return found


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc for the viewer's processes")
def test_a_stopped_web_viewer_leaves_no_process_behind(tmp_path: Path) -> None:
    """SIGTERM (a supervisor, or ``timeout``) and SIGINT to ``rig view --web``: the viewer
    stops with it, and the rig exits 0 (its documented end) with one line. Before, the rig
    stopped the ``rerun`` script, which died alone and left Rerun's binary serving the port,
    with nobody to stop it."""
    import signal
    import subprocess
    import sys
    import time

    rrd = _small_recording(tmp_path / "campaign.rrd")
    for sig in (signal.SIGTERM, signal.SIGINT):
        web, data = _free_ports(2)
        rig = subprocess.Popen(
            [str(Path(sys.executable).parent / "rig"), "view", str(tmp_path), "--web",
             "--port", str(web), "--grpc-port", str(data)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            cwd=Path(__file__).parents[1],
        )  # fmt: skip
        try:
            line = rig.stdout.readline()
            assert "open http://127.0.0.1:" in line, (line, rig.stderr.read())
            assert _processes_naming(str(rrd)), "no viewer serving"
            rig.send_signal(sig)
            assert rig.wait(timeout=30) == 0  # how it is meant to end
            assert rig.stderr.read() == "the web viewer stopped\n"
            deadline = time.monotonic() + 10
            while _processes_naming(str(rrd)) and time.monotonic() < deadline:
                time.sleep(0.1)
            left = _processes_naming(str(rrd))
        finally:
            for pid in _processes_naming(str(rrd)):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            if rig.poll() is None:
                rig.kill()
            rig.wait()
        assert not left, f"{signal.Signals(sig).name}: processes left serving: {left}"


def test_the_viewers_reason_is_its_error_line() -> None:
    """What Rerun 0.41 printed (recorded here): its argument parser's error before a hint,
    and log lines in colour, the INFO ones first."""
    from rig.app.viz import viewer_error

    clap = (
        "error: invalid value '99999' for '--web-viewer-port <WEB_VIEWER_PORT>': 99999 is not "
        "in 0..=65535\n\nFor more information, try '--help'.\n"
    )
    assert viewer_error(clap).startswith("error: invalid value '99999'")
    logged = (
        "\x1b[2m2026-12-17T06:50:47.104985Z\x1b[0m \x1b[32m INFO\x1b[0m "
        "\x1b[2mre_perf_telemetry::telemetry\x1b[0m\x1b[2m:\x1b[0m Telemetry initialized\n"
        "\x1b[2m2026-12-17T06:50:47.106150Z\x1b[0m \x1b[33m WARN\x1b[0m "
        "\x1b[2mrerun::commands::entrypoint\x1b[0m\x1b[2m:\x1b[0m Address already in use "
        "(os error 98)\n"
    )
    assert viewer_error(logged) == "Address already in use (os error 98)"
    assert viewer_error("") == "no message"
    assert viewer_error("one\nlast words\n") == "last words"


def test_report_false_skips_the_plots_and_rig_report_makes_them_later(tmp_path: Path) -> None:
    """Unattended re-identification: no report.html and no schedule plot (matplotlib is not
    even imported, nor scipy.signal or scipy.optimize: each process's start-up, long in an
    emulated VM), the rest as always; ``rig report`` draws it from the folder later."""
    import subprocess
    import sys

    probe = (
        "import sys, dataclasses; from pathlib import Path; sys.path.insert(0, 'tests'); "
        "from conftest import bench; from rig.app.campaign import run_campaign; "
        f"r = run_campaign(bench(line_speeds_m_min=(30.0,), report=False), Path({str(tmp_path)!r}),"
        " name='c', progress=None); "
        "print([m for m in ('matplotlib', 'scipy.signal', 'scipy.optimize') if m in sys.modules],"
        " r.runs[0].outcome.status)"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          cwd=Path(__file__).parents[1], timeout=300, check=True)  # fmt: skip
    assert done.stdout.split() == ["[]", "ok"]
    folder = tmp_path / "c"
    assert (folder / "summary.json").exists() and (folder / "campaign.rrd").exists()
    assert not (folder / "report.html").exists()
    assert main(["report", str(folder)]) == 0
    assert (folder / "report.html").exists()
