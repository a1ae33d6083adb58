"""The main job end to end over python-can's virtual bus: driver, drive, logs, ident, Rerun."""

from __future__ import annotations

import gc
import itertools
import json
import math
import os
import signal
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np
import pytest
from conftest import DEFAULT_PLANT, bench, linear_plant, read_table

from ramprig_configs.device import DriveConfig
from rig.app.campaign import resume_campaign, run_campaign
from rig.app.config import LOG_SUFFIXES, CampaignConfig, load_bench
from rig.app.offline import identify_path
from rig.cli import main
from rig.core.driver import Driver, Phase

ROOT = Path(__file__).parent.parent


@pytest.fixture(scope="module")
def default_campaign(tmp_path_factory: pytest.TempPathFactory):
    """The default drive at a small-signal and at a slew-limited line speed."""
    out = tmp_path_factory.mktemp("campaign")
    return run_campaign(bench(line_speeds_m_min=(30.0, 90.0), report=True), out, progress=None)


@pytest.fixture(scope="module")
def moments_campaign(tmp_path_factory: pytest.TempPathFactory):
    """The same with the paper's method, as the paper identified its drive."""
    out = tmp_path_factory.mktemp("campaign")
    cfg = bench(line_speeds_m_min=(30.0, 90.0), ident={"method": "moments"})
    return run_campaign(cfg, out, progress=None)


@pytest.mark.parametrize("row", read_table("paper_table2_systems.csv"), ids=lambda r: str(r))
def test_table2_systems_over_the_virtual_bus(row: dict[str, float], tmp_path: Path) -> None:
    """Each row of the paper's Table 2 as a linear plant behind the CAN node: a_0..a_2 within
    0.5% of the table, with the frames' 0.1 mm/s quantisation and the drive's held commands.
    The table's systems answer on their own time scale: the slowest, 1/(s^2 + 11 s + 30)
    at the 1.6 m/s cap, leaves the 5 mm/s rest band 0.6 s into its ramp, after the 0.5 s
    a flying-saw drive is given (``response_timeout_s``); and their static gains (1/a_0, up
    to 5, down to 1/30) are no velocity drive's (``overspeed_ratio`` and
    ``underspeed_ratio`` off)."""
    a = (row["a0"], row["a1"], row["a2"])
    setpoint = min(1.5 * a[0], 1.6)  # the velocity stays within the DBC's +-3.27 m/s
    cfg = bench(
        linear_plant(tmp_path, a),
        line_speeds_m_min=(60 * setpoint,),
        ramp_time_s=row["ramp_time_s"],
        max_slope_m_s2=1000.0,
        response_timeout_s=1.0,
        overspeed_ratio=0.0,
        underspeed_ratio=0.0,
    )
    result = run_campaign(cfg, tmp_path / "out", progress=None)
    run = result.runs[0]
    assert run.outcome.status == "ok", run.outcome.reason
    assert run.ident is not None
    np.testing.assert_allclose(run.ident.model.a[:3], a, rtol=5e-3)


def test_the_travel_either_side_comes_from_the_stroke_and_the_start_position(
    tmp_path: Path,
) -> None:
    """The budgets a run gets: ahead, the stroke's half less the start position; behind,
    the stroke's half plus it; each less the 0.2 m end-stop margin. On the virtual bus the
    simulated drive's own (a 5 m stroke, started 2.2 m behind mid-stroke); ``travel_m``
    alone says nothing of the rear. A carriage started inside the rear margin is refused."""
    from rig.app.config import ConfigError
    from rig.app.embedded import rear_budget_m, travel_budget_m

    on_a_bench = bench(stroke_m=3.0, start_position_m=-1.0)
    assert travel_budget_m(on_a_bench) == pytest.approx(3.0 / 2 + 1.0 - 0.2)
    assert rear_budget_m(on_a_bench) == pytest.approx(3.0 / 2 - 1.0 - 0.2)
    simulated = bench()
    assert travel_budget_m(simulated) == pytest.approx(2.5 + 2.2 - 0.2)
    assert rear_budget_m(simulated) == pytest.approx(2.5 - 2.2 - 0.2)
    assert rear_budget_m(bench(travel_m=2.0)) == math.inf
    with pytest.raises(ConfigError, match=r"^campaign\.start_position_m: the carriage starts "
                       r"0\.1 m from the rear end stop, inside the 0\.2 m kept clear"):  # fmt: skip
        rear_budget_m(bench(stroke_m=3.0, start_position_m=-1.4))
    near_the_rear = tmp_path / "plant.toml"
    near_the_rear.write_text(DEFAULT_PLANT.read_text().replace(
        "initial_position_m = -2.2", "initial_position_m = -2.4"))  # fmt: skip
    with pytest.raises(ConfigError, match=r"^the simulated drive: the carriage starts 0\.1 m"):
        rear_budget_m(bench(near_the_rear))


def test_default_drive_small_signal_and_slew_limited(moments_campaign) -> None:
    small, fast = moments_campaign.runs
    assert small.outcome.status == fast.outcome.status == "ok"
    m = small.ident.model
    assert m.order == 2
    assert m.wn_rad_s == pytest.approx(10.847, rel=0.03)  # paper's eq. (40)
    assert m.zeta == pytest.approx(0.6928, abs=0.03)
    # 90 m/min ramps at 4.3 m/s^2, beyond the pump's slew limit: a slower drive.
    assert fast.ident.model.a1_over_a0_s > 1.3 * m.a1_over_a0_s
    rows = moments_campaign.rows
    assert rows[1]["dL_mm"] > 5 * rows[0]["dL_mm"] > 0


def test_default_campaign_refined_with_uncertainty(default_campaign) -> None:
    """The default method: the 2nd-order-plus-dead-time fit finds the design pair (eq. 41)
    at small signal, with 95% intervals that cover it, and the slew limit at 90 m/min."""
    small, fast = default_campaign.runs
    res = small.ident
    assert res.method == "refined" and res.model.order == 2
    unc = res.uncertainty
    assert abs(res.model.wn_rad_s - 12.55) < max(3 * 1.96 * unc.wn_std_rad_s, 0.03 * 12.55)
    assert res.model.zeta == pytest.approx(0.70, abs=0.03)
    assert 0.010 < res.delay_s < 0.030
    assert fast.ident.t_eq_s > 1.3 * res.t_eq_s
    row = default_campaign.rows[0]
    assert row["wn_std_rad_s"] == unc.wn_std_rad_s and row["delay_s"] == res.delay_s


def test_offline_reidentification_equals_online(default_campaign) -> None:
    for run in default_campaign.runs:
        result, rec, _ = identify_path(run.folder, CampaignConfig())
        for name in ("t_s", "u", "y"):
            np.testing.assert_array_equal(getattr(rec.record, name), getattr(run.record, name))
        assert result.model.a == run.ident.model.a


def test_run_folder_contents(default_campaign) -> None:
    folder = default_campaign.folder
    summary = json.loads((folder / "summary.json").read_text())["runs"]
    assert [r["line_speed_m_min"] for r in summary] == [30.0, 90.0]
    assert (folder / "summary.csv").read_text().splitlines()[0].startswith("run,line_speed")
    for run in default_campaign.runs:
        doc = json.loads((run.folder / "result.json").read_text())
        assert doc["status"] == "ok" and doc["reason"] == ""
        assert doc["identification"]["a"] == list(run.ident.model.a)
        frames = doc["frames"]
        assert frames["lost"] == frames["gaps"] == 0 and frames["rejected"] == {}
        assert doc["config"]["campaign"]["cycle_s"] == 0.005
        assert doc["versions"]["python-can"].startswith("4.")
        with can.LogReader(str(run.folder / "frames.blf")) as reader:
            n = sum(1 for _ in reader)
        assert n == frames["sent"] + frames["received"]
        record = np.genfromtxt(run.folder / "record.csv", delimiter=",", names=True)
        np.testing.assert_allclose(record["y"], run.record.y, atol=1e-6)


def test_rerun_recording_holds_the_curves_and_the_schedule(default_campaign) -> None:
    from rerun.chunk import RrdReader

    store = RrdReader(str(default_campaign.folder / "campaign.rrd")).store()
    entities: dict[str, list[float]] = {}
    static: dict[str, dict[str, object]] = {}
    for chunk in store.stream():
        batch = chunk.to_record_batch()
        if chunk.is_static:
            static.setdefault(chunk.entity_path, {}).update(
                {name: batch.column(name).to_pylist() for name in batch.schema.names}
            )
            continue
        column = next(c for c in batch.schema.names if c.endswith("Scalars:scalars"))
        values = [v[0] for v in batch.column(column).to_pylist()]
        entities.setdefault(chunk.entity_path, []).extend(values)
    small, fast = default_campaign.runs
    name = small.folder.name
    assert {f"/runs/{name}/{s}" for s in ("command", "measured", "model", "residual")} <= set(
        entities
    )
    np.testing.assert_allclose(entities[f"/runs/{name}/measured"], small.record.y)
    # From the ramp start on: the residual is the one ident's fit measures.
    residual = np.asarray(entities[f"/runs/{name}/residual"])
    assert residual.size == np.count_nonzero(small.record.t_s >= small.ident.facts.ramp_start_s)
    assert np.sqrt(np.mean(residual**2)) == pytest.approx(small.ident.fit.rmse, rel=1e-9)
    model = np.asarray(entities[f"/runs/{name}/model"])
    np.testing.assert_allclose(model + residual, small.record.y[-residual.size :], atol=1e-12)
    # The 90 m/min run's saturated samples are marked at their measured values.
    flagged = fast.record.saturated
    assert flagged is not None and flagged.any()
    saturated = entities[f"/runs/{fast.folder.name}/saturated"]
    np.testing.assert_allclose(saturated, fast.record.y[flagged])
    # The schedule is static (it shows on any timeline): a PNG plot and the table, whose
    # T_eq is the summary's.
    blob = static["/schedule/plot"]["EncodedImage:blob"][0][0]
    assert bytes(blob[:4]) == b"\x89PNG"
    text = static["/schedule/table"]["TextDocument:text"][0][0]
    for run in default_campaign.runs:
        assert f"| {1e3 * run.ident.t_eq_s:.1f} ± " in text


def view_origins(rrd: Path) -> list[set[str]]:
    """The views' origins of each blueprint ``rrd`` holds."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(rrd))
    layouts = []
    for entry in reader.blueprints():
        origins: set[str] = set()
        for chunk in reader.store(store=entry).stream():
            batch = chunk.to_record_batch()
            if "ViewBlueprint:space_origin" in batch.schema.names:
                for value in batch.column("ViewBlueprint:space_origin").to_pylist():
                    origins.update(value)
        layouts.append(origins)
    return layouts


def test_the_recording_lays_out_what_it_holds(default_campaign, tmp_path: Path) -> None:
    """A panel is laid out only for what the recording has: the schedule's plot where a run
    was identified, its tables where a schedule was made (``report = true``); never an
    empty panel with the viewer's "No data available"."""
    names = [run.folder.name for run in default_campaign.runs]
    runs = {f"runs/{name}" for name in names}
    assert view_origins(default_campaign.folder / "campaign.rrd") == [
        runs | {"schedule/plot", "schedule/table"}
    ]
    plant = linear_plant(tmp_path, (1.0, 0.2, 0.01), "[faults]\nstop_after_s = 1.0\n")
    aborted = run_campaign(bench(plant, line_speeds_m_min=(30.0,), watchdog_cycles=10,
                                 report=True), tmp_path / "out", progress=None)  # fmt: skip
    assert aborted.runs[0].ident is None
    layouts = view_origins(aborted.folder / "campaign.rrd")
    # The layout made before the run, and the one made at its end (the active one: the
    # viewer shows the last it was sent, checked by eye in its screenshot).
    run = {f"runs/{aborted.runs[0].folder.name}"}
    assert sorted(layouts, key=len) == [run | {"schedule/table"},
                                        run | {"schedule/plot", "schedule/table"}]  # fmt: skip
    quiet = run_campaign(bench(line_speeds_m_min=(30.0,), report=False), tmp_path / "quiet",
                         progress=None)  # fmt: skip
    assert view_origins(quiet.folder / "campaign.rrd") == [{f"runs/{quiet.runs[0].folder.name}"}]


def test_watchdog_aborts_safely_and_keeps_the_log(tmp_path: Path) -> None:
    plant = linear_plant(tmp_path, (1.0, 0.2, 0.01), "[faults]\nstop_after_s = 1.0\n")
    cfg = bench(plant, line_speeds_m_min=(30.0,), watchdog_cycles=10)
    result = run_campaign(cfg, tmp_path / "out", progress=None)
    run = result.runs[0]
    assert run.outcome.status == "aborted"
    assert run.outcome.reason.startswith("watchdog: no valid feedback for 10 cycles")
    doc = json.loads((run.folder / "result.json").read_text())
    assert doc["status"] == "aborted" and doc["identification"] is None
    with can.LogReader(str(run.folder / "frames.blf")) as reader:
        frames = list(reader)
    commands = [f for f in frames if f.arbitration_id == 0x201]
    last = commands[-1]
    assert last.data[1] & 0x10 == 0  # Enable low at the end
    assert int.from_bytes(last.data[2:4], "little", signed=True) == 0  # setpoint zero
    assert any(f.arbitration_id == 0x181 for f in frames)  # what was received is kept


PATIENT_WATCHDOG_CYCLES = 100
"""On the wall clock the drive is a thread beside pytest's other workers; on a loaded
machine it stalls now and then past the default 20 cycles (0.1 s), and the watchdog rightly
aborts. These tests are about the clocks; the watchdog's own tests use a short one."""
PATIENT_DEADLINE_MS = 5 * PATIENT_WATCHDOG_CYCLES
"""And a CANopen drive's deadline as patient: its own timer, on the wall clock, would stop
the run on such a stall (as it must on a bench: the deadline's own tests use a short one)."""
PROTOCOLS = pytest.mark.parametrize(
    "drive",
    [DriveConfig(), DriveConfig(protocol="canopen", command_deadline_ms=PATIENT_DEADLINE_MS)],
    ids=["dbc", "canopen"],
)


@PROTOCOLS
def test_ctrl_c_brings_the_drive_to_rest_then_stops(tmp_path: Path, drive: DriveConfig) -> None:
    """A real SIGINT mid-ramp (the user's Ctrl-C): ramp down, rest, disable, then stop."""
    cfg = bench(
        linear_plant(tmp_path, (1.0, 0.2, 0.01)), line_speeds_m_min=(30.0, 60.0), drive=drive
    )
    cycles = itertools.count()
    last: list[Driver] = []
    before = signal.getsignal(signal.SIGINT)

    def interrupt(driver: Driver) -> None:
        last[:] = [driver]
        if next(cycles) == 200:
            os.kill(os.getpid(), signal.SIGINT)

    result = run_campaign(cfg, tmp_path / "out", name="c", progress=None, on_cycle=interrupt)
    driver = last[0]
    assert result.stopped_by == signal.SIGINT and result.halted == "stopped by SIGINT"
    assert driver.phase is Phase.DONE and driver.motion.rest_confirmed
    assert driver.outcome.status == "aborted" and "stopped by SIGINT" in driver.outcome.reason
    assert driver.setpoint_m_s == 0.0
    folder = tmp_path / "out" / "c"
    summary = json.loads((folder / "summary.json").read_text())["runs"]
    assert [r["status"] for r in summary] == ["aborted"]  # and the second run never started
    doc = json.loads((folder / "01_30mpm" / "result.json").read_text())
    assert doc["status"] == "aborted" and doc["stopped_by"] == "SIGINT"
    assert signal.getsignal(signal.SIGINT) is before  # put back
    # The person's own stop: --resume makes the stopped run again (its folder kept beside,
    # as a killed run's), then the one that never started; no acknowledgment asked.
    again = resume_campaign(folder, progress=None)
    assert [r.outcome.status for r in again.runs] == ["ok", "ok"] and again.halted is None
    kept = json.loads((folder / "01_30mpm.interrupted" / "result.json").read_text())
    assert kept["stopped_by"] == "SIGINT"


def _freeze_counts(counts: list[int]) -> Callable[[Driver], None]:
    """An on_cycle hook that notes how many objects are frozen, every 100th cycle (the
    count walks the frozen list: 0.6 ms for 140,000 objects, too much for every cycle of a
    realtime run)."""

    def note(driver: Driver) -> None:
        if driver.cycle % 100 == 0:
            counts.append(gc.get_freeze_count())

    return note


@PROTOCOLS
def test_realtime_clock_on_the_virtual_bus(tmp_path: Path, drive: DriveConfig) -> None:
    """A realtime run: on time, identified, and run with the heap that was there before it
    frozen out of the collector's way (a full collection of a few runs' objects is a stall
    of several periods), unfrozen after it."""
    frozen: list[int] = []
    cfg = bench(
        linear_plant(tmp_path, (1.0, 0.05)),
        drive=drive,
        line_speeds_m_min=(30.0,),
        clock="realtime",
        hold_before_s=0.2,
        min_record_s=0.5,
        ident={"tail_tolerance": 1e-2},
        watchdog_cycles=PATIENT_WATCHDOG_CYCLES,
    )
    hook = _freeze_counts(frozen)
    run = run_campaign(cfg, tmp_path / "out", progress=None, on_cycle=hook).runs[0]
    assert run.outcome.status == "ok", run.outcome.reason
    assert frozen and min(frozen) > 10_000 and gc.get_freeze_count() == 0
    doc = json.loads((run.folder / "result.json").read_text())
    assert doc["cycle_period_deviation_s"]["p50"] < 0.005  # measured and reported
    assert run.ident.model.a[1] == pytest.approx(0.05, rel=0.1)


def test_a_lockstep_run_leaves_the_collector_alone(tmp_path: Path) -> None:
    """No stall to avoid off the wall clock, and a full collection before each run would
    cost a lockstep campaign a good part of its time."""
    frozen: list[int] = []
    cfg = bench(linear_plant(tmp_path, (1.0, 0.05)), line_speeds_m_min=(30.0,))
    hook = _freeze_counts(frozen)
    run = run_campaign(cfg, tmp_path / "out", progress=None, on_cycle=hook).runs[0]
    assert run.outcome.status == "ok" and frozen and max(frozen) == 0


@PROTOCOLS
def test_free_running_drive_recorded_by_timestamps(tmp_path: Path, drive: DriveConfig) -> None:
    """A drive on its own 5 ms period, not answering SYNC: the record is timed by the bus
    timestamps, resampled by ident if they jitter, and re-identified alike from the log."""
    a = (1.0, 0.3, 0.02)
    cfg = bench(
        linear_plant(tmp_path, a),
        drive=drive,
        line_speeds_m_min=(30.0,),
        clock="free",
        hold_before_s=0.2,
        ident={"tail_tolerance": 1e-2},
        watchdog_cycles=PATIENT_WATCHDOG_CYCLES,
    )
    run = run_campaign(cfg, tmp_path / "out", progress=None).runs[0]
    assert run.outcome.status == "ok", run.outcome.reason
    t = run.record.t_s
    assert np.all(np.diff(t) > 0) and np.median(np.diff(t)) == pytest.approx(0.005, rel=0.2)
    # Timed by the wall clock, not exact as in lockstep: a_1/a_0 within 1.5 ms of 300 ms on
    # this machine, loaded or not, and the dead time is the time the drive takes to pick a
    # command up on its own period (0 to 5 ms): the model may lag the drive, never lead it.
    # A drive that sent the velocity at the end of its cycle, stamped at its start (the old
    # simulated one), gave a model 3 ms ahead of the drive on the DBC: a_1 short, a_2 6 %.
    assert run.ident.model.a[0] == pytest.approx(a[0], rel=1e-3)
    assert run.ident.model.a[1] == pytest.approx(a[1], abs=1.5e-3)
    assert run.ident.model.a[2] == pytest.approx(a[2], rel=0.03)
    assert a[1] / a[0] - 5e-4 <= run.ident.t_eq_s <= a[1] / a[0] + cfg.campaign.cycle_s + 1e-3
    offline, _, _ = identify_path(run.folder, CampaignConfig())
    np.testing.assert_allclose(offline.model.a, run.ident.model.a, rtol=1e-6)


@pytest.mark.parametrize("suffix", LOG_SUFFIXES)
def test_every_frame_log_format_writes_and_reads_back(suffix: str, tmp_path: Path) -> None:
    """Each suffix the config allows: written by python-can, read back by python-can to the
    same model, and as many frames as the run counted."""
    cfg = bench(linear_plant(tmp_path, (1.0, 0.3, 0.02)), line_speeds_m_min=(30.0,),
                frames_suffix=suffix)  # fmt: skip
    run = run_campaign(cfg, tmp_path / "out", progress=None).runs[0]
    log = run.folder / f"frames{suffix}"
    with can.LogReader(str(log)) as reader:
        assert sum(1 for _ in reader) == run.counters["log_written"]
    result, _, _ = identify_path(log, cfg.campaign)
    assert result.model.a == run.ident.model.a


def test_an_mf4_log_reads_back_with_asammdf(tmp_path: Path) -> None:
    """Not only python-can: asammdf, the MDF library itself, sees the bus frames (the ASAM
    bus-logging layout CANalyzer and CANape open)."""
    from asammdf import MDF

    cfg = bench(linear_plant(tmp_path, (1.0, 0.3, 0.02)), line_speeds_m_min=(30.0,),
                frames_suffix=".mf4")  # fmt: skip
    run = run_campaign(cfg, tmp_path / "out", progress=None).runs[0]
    mdf = MDF(str(run.folder / "frames.mf4"))
    ids = mdf.get("CAN_DataFrame.ID", raw=True).samples
    assert len(ids) > 0.9 * run.counters["log_written"]
    assert {0x080, 0x181, 0x201} <= {int(i) & 0x1FFFFFFF for i in ids}  # SYNC, feedback, command


def test_profile_beyond_the_limits_sends_nothing(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    assert main(["run", "--line-speed", "200", "--out", str(out)]) == 2
    assert capsys.readouterr().err == (
        "error: setpoint 3.333 m/s exceeds the limit max_setpoint_m_s = 1.6\n"
    )
    assert not out.exists()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[campaign]\nline_speeds_m_min = []\n", "campaign.line_speeds_m_min: give at least"),
        ("[campaign]\ncycle_s = 0.5\n", "campaign.cycle_s: 0.5 is outside the allowed range"),
        ("[campaign]\nclock = 'fast'\n", "campaign.clock: 'fast' is not one of"),
        ("[campaing]\n", "campaing: unknown key; did you mean campaign? (allowed: bus, "),
        (
            "[campaign]\nwatchdog = 3\n",
            "campaign.watchdog: unknown key; did you mean watchdog_cycles?",
        ),
        ("[bus]\nzzz = 1\n", "bus.zzz: unknown key (allowed: "),
        ("[bus]\nbitrate = 'fast'\n", "bus.bitrate: expected a number"),
        ("[campaign]\nframes_suffix = '.txt'\n", "campaign.frames_suffix: '.txt' is not one"),
        ("[campaign]\nramp_time_s = 1.0\nacceleration_m_s2 = 2.0\n", "not both"),
    ],
)
def test_bad_bench_config(tmp_path: Path, capsys, text: str, message: str) -> None:
    path = tmp_path / "bench.toml"
    path.write_text(text)
    assert main(["campaign", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}") and message in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_the_default_config_is_valid() -> None:
    cfg = load_bench()
    assert cfg.embedded and cfg.plant_path == DEFAULT_PLANT
    assert cfg.campaign.design_t_eq_s == pytest.approx(2 * 0.70 / 12.55)


def test_cli_campaign_exit_codes(tmp_path: Path, capsys) -> None:
    plant = linear_plant(tmp_path, (1.0, 0.2, 0.01), "[faults]\nstop_after_s = 0.8\n")
    argv = ["run", "--line-speed", "30", "--plant", str(plant), "--out", str(tmp_path), "--quiet"]
    assert main(argv) == 1  # aborted by the watchdog
    out = capsys.readouterr().out
    assert "aborted" in out and "campaign folder:" in out
    plant.write_text('kind = "linear"\na = [1.0, 0.2, 0.01]\n')
    assert main(argv) == 0


def test_view_needs_a_recording(tmp_path: Path, capsys) -> None:
    assert main(["view", str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith(f"error: {tmp_path / 'campaign.rrd'}: no recording")


def test_viewer_is_bound_to_loopback(monkeypatch: pytest.MonkeyPatch) -> None:
    """Rerun's viewer listens on every interface unless told: ramprig always tells it."""
    import subprocess

    import rig.app.viz as viz

    started: list[list[str]] = []
    monkeypatch.setattr(subprocess, "Popen", lambda cmd, **kw: started.append(cmd))
    url = viz.spawn_viewer(9999)
    assert started[0][1:5] == ["--bind", "127.0.0.1", "--port", "9999"]
    assert url == "rerun+http://127.0.0.1:9999/proxy"


def test_a_lockstep_log_is_stamped_in_bus_time(default_campaign) -> None:
    """SYNC every cycle_s in the log, however fast the loop ran: the log replays (can.player,
    CANalyzer) at the speed of the bus it simulates."""
    run = default_campaign.runs[0]
    with can.LogReader(str(run.folder / "frames.blf")) as reader:
        frames = list(reader)
    syncs = np.array([f.timestamp for f in frames if f.arbitration_id == 0x080])
    np.testing.assert_allclose(np.diff(syncs), 0.005, atol=2e-6)
    feedback = [f.timestamp for f in frames if f.arbitration_id == 0x181]
    assert feedback[-1] - syncs[0] == pytest.approx((syncs.size - 0.5) * 0.005, abs=0.006)
    # On the wall-clock epoch of the run's start.
    assert abs(syncs[0] - (run.folder / "frames.blf").stat().st_mtime) < 60


def test_identifying_a_campaign_folder_names_its_runs(default_campaign, capsys) -> None:
    folder = default_campaign.folder
    assert main(["identify", str(folder)]) == 2
    assert capsys.readouterr().err == (
        f"error: {folder}: a campaign folder, not a run's; identify one of its runs "
        f"(01_30mpm, 02_90mpm), e.g. rig identify {folder / '01_30mpm'}\n"
    )


def test_the_record_file_gives_the_runs_model(default_campaign, capsys) -> None:
    """record.csv carries what the run knew in its sidecar (the input held between samples,
    the ramp, the campaign's identification settings): the same model as the run folder."""
    run = default_campaign.runs[0]
    side = json.loads((run.folder / "record.json").read_text())
    assert side["intersample"] == "zoh" and side["ident"]["order"] == 2
    assert main(["identify", str(run.folder / "record.csv"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["order"] == 2 and doc["intersample"] == "zoh" and doc["baseline"] == "fit"
    np.testing.assert_allclose(doc["a"], run.ident.model.a, rtol=1e-6)
    assert doc["t_eq_s"] == pytest.approx(run.ident.t_eq_s, rel=1e-6)


@pytest.mark.parametrize("suffix", [".log", ".asc", ".trc"])
def test_a_bad_line_in_a_text_log_is_skipped_and_counted(
    suffix: str, tmp_path: Path, capsys
) -> None:
    """The same rule for every text format: a line that does not parse is skipped and
    counted (a warning), the rest identified; a clean log counts none."""
    from rig.app.offline import LogSource

    cfg = bench(linear_plant(tmp_path, (1.0, 0.3, 0.02)), line_speeds_m_min=(30.0,),
                frames_suffix=suffix)  # fmt: skip
    run = run_campaign(cfg, tmp_path / "out", progress=None).runs[0]
    log = run.folder / f"frames{suffix}"
    clean = LogSource(log)
    frames = sum(1 for _ in clean.frames())
    clean.close()
    assert clean.bad_lines == 0 and frames == run.counters["log_written"]
    lines = log.read_text().splitlines()
    k = next(i for i in range(len(lines) // 2, len(lines)) if "181" in lines[i])  # feedback
    lines[k] = lines[k][: len(lines[k]) // 2] + " garbage ZZ"
    log.write_text("\n".join(lines) + "\n")
    assert main(["identify", str(log), "--json"]) == 0
    out, err = capsys.readouterr()
    assert "1 line(s) that are not CAN frames skipped" in err
    assert json.loads(out)["order"] == run.ident.model.order
