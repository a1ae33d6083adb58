"""The history of campaigns and the drift alarm.

Oracles: the cut cycle (``rig.app.cutcycle``: the simulated carriage's position at the cut,
through the rig's whole stack) for the cut-length error a drifted drive causes with the
baseline's compensation; the closed form of that error for the alarm's threshold; the
campaign folders' own files for what the database gives back; SQLite's and PostgreSQL's
own counts for concurrent writers.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import DEFAULT_PLANT, bench

from rig.app.campaign import resume_campaign, run_campaign
from rig.app.cutcycle import CutSetting, cut_cycle
from rig.app.drift import drift, speed_drift
from rig.app.history import PENDING_FILE, entry, open_history
from rig.cli import main
from rig.errors import RigError
from rig.io.history_db import MIGRATIONS, HistoryDB, HistoryError

SPEEDS = (30.0, 60.0)
POSTGRES_URL = os.environ.get("RAMPRIG_POSTGRES_URL")
HOW_TO_POSTGRES = (
    'needs a PostgreSQL server: eval "$(.ci/postgres start)" sets RAMPRIG_POSTGRES_URL '
    "(then pytest -m postgres)"
)


def drifted_plant(tmp_path: Path, viscous_n_s_m: float) -> Path:
    """The default drive with more friction in its guides (worn rollers)."""
    text = DEFAULT_PLANT.read_text().replace(
        "viscous_n_s_m = 600.0", f"viscous_n_s_m = {viscous_n_s_m}"
    )
    assert f"viscous_n_s_m = {viscous_n_s_m}" in text
    path = tmp_path / "drifted.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def history(tmp_path_factory: pytest.TempPathFactory):
    """Three campaigns of one drive in one history: the baseline, the same drive again
    (another seed), the drive with 60 % more viscous friction."""
    out = tmp_path_factory.mktemp("history")
    worn = drifted_plant(out, 960.0)
    runs = {}
    for name, plant, seed in (("base", DEFAULT_PLANT, 1), ("same", DEFAULT_PLANT, 7),
                              ("worn", worn, 1)):  # fmt: skip
        text = plant.read_text().replace("seed = 1", f"seed = {seed}")
        path = out / f"{name}.toml"
        path.write_text(text)
        runs[name] = run_campaign(
            bench(plant=path, line_speeds_m_min=SPEEDS, report=False), out, name=name,
            progress=None,
        )  # fmt: skip
    return out, runs


def test_every_campaign_is_stored_with_its_files_figures(history) -> None:
    out, runs = history
    with open_history(f"sqlite:///{out / 'history.sqlite'}") as db:
        stored = db.campaigns()
    assert [c.folder for c in stored] == [str(runs[n].folder.resolve()) for n in runs]
    for c, name in zip(stored, runs, strict=True):
        assert c.drive_id == "flying saw carriage, tube mill"
        assert c.status == "ok" and c.versions["ramprig"]
        summary = json.loads((runs[name].folder / "summary.json").read_text())["runs"]
        for s, row in zip(c.speeds, summary, strict=True):
            assert s["line_speed_m_min"] == row["line_speed_m_min"]
            assert s["gain"] == row["gain"] and s["t_eq_s"] == row["t_eq_s"]
            assert s["a"] == (row["a0"], row["a1"], row["a2"])
            assert s["usable"] is True
        uid = json.loads((runs[name].folder / "campaign.json").read_text())["campaign_id"]
        assert c.uid == uid


def test_storing_a_campaign_again_keeps_one_copy(history) -> None:
    out, runs = history
    with open_history(f"sqlite:///{out / 'history.sqlite'}") as db:
        assert db.store(*entry(runs["same"].folder)) == "unchanged"
        assert len(db.campaigns()) == 3


def test_the_same_drive_again_is_no_drift_and_worn_guides_are(history, capsys) -> None:
    _, runs = history
    same, worn = runs["same"].history, runs["worn"].history
    assert same is not None and same.stored and same.drift is not None
    assert not same.drift.alarm, same.drift
    assert worn is not None and worn.drift is not None and worn.drift.alarm
    # K falls with the friction (K = A^2 / (A^2 + b C)): the carriage falls behind the mark.
    for s in worn.drift.speeds:
        assert s.compared and s.d_gain is not None and s.d_gain < 0 and s.cut_error_mm < -0.5


def test_the_drift_s_cut_error_is_what_the_cut_cycle_measures(history, tmp_path) -> None:
    """The baseline's compensation on the worn drive: the simulated carriage's offset at the
    cut changes by what the drift says, within the cut cycle's own resolution (a 5 ms
    sample at 1 m/s) and the first-order error of the formula."""
    out, runs = history
    v = 60.0
    row = next(r for r in runs["base"].compensation.rows if r.line_speed_m_min == v)
    setting = CutSetting("baseline", row.advance_s, row.setpoint_factor)
    offsets = {}
    for name, plant in (("base", DEFAULT_PLANT), ("worn", out / "worn.toml")):
        b = bench(plant=plant, line_speeds_m_min=(v,), report=False)
        offsets[name] = cut_cycle(b, v, setting, tmp_path / name).offset_mm
    predicted = next(s for s in runs["worn"].history.drift.speeds if s.line_speed_m_min == v)
    measured = offsets["worn"] - offsets["base"]
    print(f"cut error: predicted {predicted.cut_error_mm:.3f} mm, cut cycle {measured:.3f} mm")
    assert abs(measured) > 3.0  # the friction is a real cut-length problem ...
    assert predicted.cut_error_mm == pytest.approx(measured, abs=0.05 * abs(measured) + 0.2)


def test_the_alarm_needs_both_the_interval_and_the_tolerance() -> None:
    """e = v [(K/K_b - 1) t_move - dT_eq]; at 60 m/min (1 m/s) a 0.6 ms lag is 0.6 mm."""
    base = {"line_speed_m_min": 60.0, "status": "ok", "gain": 0.98, "t_eq_s": 0.130,
            "gain_std": 0.0, "t_eq_std_s": 1e-5, "ramp_time_s": 0.35}  # fmt: skip
    late = base | {"t_eq_s": 0.1306}
    d = speed_drift(base, late, tolerance_mm=0.5)
    assert d.cut_error_mm == pytest.approx(-0.6) and d.alarm
    assert not speed_drift(base, late, tolerance_mm=0.7).alarm  # under the tolerance
    vague = late | {"t_eq_std_s": 4e-4}
    d = speed_drift(base | {"t_eq_std_s": 4e-4}, vague, tolerance_mm=0.5)
    assert d.interval_mm == pytest.approx(1.96 * 1e3 * (2 * 4e-4**2) ** 0.5)
    assert not d.alarm  # inside the combined 95 % interval (1.1 mm)
    gain = speed_drift(base, base | {"gain": 0.98 * 1.001}, cut_after_sync_s=0.9)
    assert gain.cut_error_mm == pytest.approx(1e3 * 0.001 * (0.9 + 0.175 - 0.130))
    limited = drift("d", "b", [base], "l", [base | {"rate_limited": True}])
    assert not limited.speeds[0].compared and "rate-limited" in limited.speeds[0].note


def test_the_trend_writes_a_model_without_dead_time_as_the_campaign_does() -> None:
    """A rate-limited run's model has no dead time (0, no interval): '-' in the trend, as in
    the campaign's table, not '0.0'; a measured one with its interval."""
    from rig.app.console import to_text
    from rig.app.history_view import trend_view
    from rig.io.history_db import StoredCampaign

    def speed(v: float, delay_s: float, std: float | None, limited: bool) -> dict:
        return {"line_speed_m_min": v, "status": "ok", "reason": "", "gain": 0.98,
                "gain_std": 1e-4, "t_eq_s": 0.13, "t_eq_std_s": 1e-4, "wn_rad_s": 12.6,
                "wn_std_rad_s": 0.05, "zeta": 0.7, "zeta_std": 1e-3, "delay_s": delay_s,
                "delay_std_s": std, "rate_limited": limited}  # fmt: skip

    campaign = StoredCampaign(
        1, "u" * 32, "saw", "saw", "bench", "f", "h", "2026-12-17T07:46:00", "", "", "ok", "",
        {}, (speed(30.0, 0.021, 2.3e-4, False), speed(90.0, 0.0, None, True)),
    )  # fmt: skip
    text = to_text(trend_view([campaign]), width=160)
    fast = next(line for line in text.split("90 m/min")[1].splitlines() if line[:4] == "2026")
    slow = next(line for line in text.split("30 m/min")[1].splitlines() if line[:4] == "2026")
    assert "21.0 +-0.5" in slow
    assert fast.split()[-2:] == ["-", "rate-limited"], fast


def test_rig_history_lists_trends_and_exits_3_on_drift(history, capsys) -> None:
    out, runs = history
    assert main(["history", "--out", str(out)]) == 0
    listing = capsys.readouterr().out
    assert "flying saw carriage, tube mill" in listing and listing.count("(baseline)") == 1
    assert main(["history", "--out", str(out), "--drift"]) == 3
    assert "DRIFT" in capsys.readouterr().out
    assert main(["history", "--out", str(out), "--drive", "saw", "--trend"]) == 0
    text = capsys.readouterr().out
    assert "30 m/min" in text and "60 m/min" in text
    page = (out / "trend-flying_saw_carriage_tube_mill.html").read_text()
    assert page.count("DRIFT") >= 2 and "<svg" in page
    assert (out / "trend-flying_saw_carriage_tube_mill.rrd").stat().st_size > 1000
    # The worn drive, re-commissioned: its campaign is the baseline, and no alarm stands.
    assert main(["history", "--out", str(out), "--baseline", str(runs["worn"].folder)]) == 0
    assert main(["history", "--out", str(out), "--drift"]) == 0
    assert "its latest campaign is the drive's baseline" in capsys.readouterr().out
    assert main(["history", "--out", str(out), "--baseline", str(runs["base"].folder)]) == 0
    assert main(["history", "--out", str(out), "--drift"]) == 3


def test_a_damaged_campaign_folder_is_skipped_naming_its_file(history, tmp_path, capsys):
    import shutil

    _, runs = history
    for name in ("campaign.json", "summary.json"):
        folder = tmp_path / name
        shutil.copytree(runs["base"].folder, folder)
        (folder / name).write_text('{"runs": [')  # cut off mid-write by hand
        with pytest.raises(RigError, match=f"^{folder}: its {name} is unreadable: "):
            entry(folder)
        (folder / name).unlink()
        with pytest.raises(RigError, match=f"^{folder}: not a finished campaign \\(no {name}\\)"):
            entry(folder)


def test_history_errors_are_one_line(tmp_path, capsys) -> None:
    assert main(["history", "--out", str(tmp_path)]) == 2
    assert "no history at" in capsys.readouterr().err
    bad = tmp_path / "newer.sqlite"
    con = sqlite3.connect(bad)
    con.execute("CREATE TABLE ramprig_schema (version INTEGER NOT NULL)")
    con.execute("INSERT INTO ramprig_schema VALUES (99)")
    con.commit()
    con.close()
    assert main(["history", "--history", str(bad)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "schema version 99 is newer" in err


def test_an_old_schema_is_upgraded_with_its_campaigns(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'old.sqlite'}"
    import sqlalchemy as sa

    engine = sa.create_engine(url)
    with engine.begin() as conn:  # a version-1 database, as the first release wrote it
        MIGRATIONS[0](conn)
        conn.execute(sa.text("INSERT INTO ramprig_schema VALUES (1)"))
    engine.dispose()
    campaign, speeds = synthetic_campaign("old", 0)
    db = HistoryDB(url)  # the version-1 database, upgraded on opening
    db.close()
    with HistoryDB(url) as db:
        assert db.version == len(MIGRATIONS)
        assert db.store(campaign, speeds) == "stored"
        db.mark_baseline(campaign["drive_id"], campaign["uid"], "2026-01-01T00:00:00+00:00")
        assert db.campaigns()[0].baseline


def test_a_resumed_campaign_replaces_its_entry(tmp_path) -> None:
    """The same campaign id with more line speeds (after --resume): one entry, the new rows."""
    campaign, speeds = synthetic_campaign("resumed", 3)
    with HistoryDB(f"sqlite:///{tmp_path / 'h.sqlite'}") as db:
        assert db.store(campaign, speeds[:1]) == "stored"
        assert db.store(campaign | {"status": "ok"}, speeds) == "replaced"
        (stored,) = db.campaigns()
        assert [s["line_speed_m_min"] for s in stored.speeds] == [15.0, 30.0, 60.0]


def test_a_line_speed_twice_in_a_campaign_keeps_both_runs(tmp_path) -> None:
    campaign, speeds = synthetic_campaign("twice", 1)
    again = [speeds[1], speeds[1] | {"gain": 0.5}]  # 30 m/min, then 30 m/min again
    with HistoryDB(f"sqlite:///{tmp_path / 'h.sqlite'}") as db:
        assert db.store(campaign, again) == "stored"
        (stored,) = db.campaigns()
    assert [(s["run"], s["line_speed_m_min"], s["gain"]) for s in stored.speeds] == [
        (1, 30.0, speeds[1]["gain"]),
        (2, 30.0, 0.5),
    ]


@pytest.mark.parametrize(
    ("url", "said"),
    [
        ("foo://rig@host/db", "Can't load plugin"),  # no such database
        ("mysql://rig@host/db", "driver is not installed"),  # no MySQLdb here
        ("postgresql+pg8000://rig@host/db", "driver is not installed"),
    ],
)
def test_a_history_url_that_cannot_work_is_refused_before_the_campaign(
    tmp_path, capsys, url: str, said: str
) -> None:
    """Before, such a URL was found after every run (a warning, a pending mark, and the same
    at every later campaign): now one line and exit 2, with no folder made and no frame sent,
    from the option and from the config's [history] url, on a new campaign and a resume."""
    out = tmp_path / "out"
    assert main(["campaign", "--out", str(out), "--quiet", "--history", url]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and said in err and not out.exists(), err
    b = bench(line_speeds_m_min=(30.0,), report=False)
    configured = dataclasses.replace(b, history=dataclasses.replace(b.history, url=url))
    with pytest.raises(RigError, match=said):
        run_campaign(configured, out, name="c", progress=None)
    assert not out.exists()
    done = run_campaign(b, out, name="c", progress=None)
    with pytest.raises(RigError, match=said):
        resume_campaign(done.folder, progress=None, history_url=url)


def test_a_database_that_is_down_costs_the_campaign_nothing(tmp_path, capsys) -> None:
    """Port 1 on loopback refuses at once: the campaign ends as it would, with a warning and
    a pending mark; rig history sync uploads it later, once."""
    down = "postgresql://rig@127.0.0.1:1/ramprig"
    b = bench(line_speeds_m_min=(30.0,), report=False)
    result = run_campaign(b, tmp_path, name="offline", progress=None, history_url=down)
    assert result.all_ok and result.history is not None and not result.history.stored
    assert "rig history sync" in result.history.message
    assert (result.folder / PENDING_FILE).is_file()
    url = str(tmp_path / "later.sqlite")
    assert main(["history", "sync", str(tmp_path), "--history", url]) == 0
    assert "stored" in capsys.readouterr().out
    assert not (result.folder / PENDING_FILE).exists()
    assert main(["history", "sync", str(result.folder), "--history", url]) == 0
    assert "unchanged" in capsys.readouterr().out
    with open_history(f"sqlite:///{url}") as db:
        assert len(db.campaigns()) == 1


def test_a_campaign_prints_the_drift_and_exits_3(history, tmp_path, capsys) -> None:
    out, _ = history
    plant = drifted_plant(tmp_path, 960.0)
    code = main(["campaign", "--out", str(out), "--plant", str(plant), "--line-speeds", "60",
                 "--quiet", "--name", "worn-again"])  # fmt: skip
    text = capsys.readouterr().out
    assert code == 3, text
    assert "drift alarm" in text
    report = (out / "worn-again" / "report.html").read_text()
    assert "History of this drive (4 campaigns)" in report and "Drift alarm" in report
    assert report.count("DRIFT") >= 2  # the worn campaigns, against the baseline


def test_a_drive_never_identified_has_no_baseline_until_it_is(tmp_path, capsys) -> None:
    """A first campaign that halts (the feedback frozen on the ramp) is stored but is no
    commissioning: the console says there is no baseline yet, not that it is one; the next
    campaign with an identified line speed is the baseline, and says so."""
    frozen = tmp_path / "frozen.toml"
    frozen.write_text(DEFAULT_PLANT.read_text() + "\n[faults]\nfrozen_feedback_at_s = 0.8\n")
    out = tmp_path / "logs"
    args = ["campaign", "--out", str(out), "--line-speeds", "30", "--quiet"]
    assert main([*args, "--plant", str(frozen), "--name", "halted"]) == 1
    text = capsys.readouterr().out
    assert "history: no baseline yet: no campaign of this drive has an identified" in text
    assert "its baseline" not in text
    assert main(["history", "--out", str(out), "--drift"]) == 0
    assert ": no baseline yet" in capsys.readouterr().out
    # Nor can a person make it one: there is nothing to compare with it. A mark an older rig
    # let through is passed over.
    assert main(["history", "--out", str(out), "--baseline", str(out / "halted")]) == 2
    err = capsys.readouterr().err
    assert "has no identified line speed" in err and "cannot be the baseline" in err
    with open_history(f"sqlite:///{out / 'history.sqlite'}") as db:
        halted = db.campaigns()[0]
        db.mark_baseline(halted.drive_id, halted.uid, "2026-12-17T00:00:00+00:00")
    assert main(["history", "--out", str(out), "--drift"]) == 0
    assert ": no baseline yet" in capsys.readouterr().out
    assert main(["history", "--out", str(out), "--trend"]) == 0
    table = capsys.readouterr().out.splitlines()
    row = next(line for line in table if line.startswith("20"))  # the date whole, then "-"s
    assert row.split()[2:] == ["-"] * 5 + ["aborted"], row
    assert any(line.endswith("aborted: underspeed: the drive's measured speed has not risen "
                             "for 0.5 s at less") for line in table)  # fmt: skip
    trend = next(out.glob("trend-*.html")).read_text()
    assert "no figures to plot" in trend and "<svg" not in trend  # no empty axes
    assert main([*args, "--plant", str(DEFAULT_PLANT), "--name", "healthy"]) == 0
    assert "history: this campaign is the drive's baseline" in capsys.readouterr().out
    report = (out / "healthy" / "report.html").read_text()
    assert "History of this drive (2 campaigns)" in report
    assert "This campaign is the drive&#x27;s baseline" in report
    # Made again from the folder: the history as the campaign's end found it, not as now.
    assert main([*args, "--plant", str(DEFAULT_PLANT), "--name", "later"]) == 0
    (out / "healthy" / "report.html").unlink()
    assert main(["report", str(out / "healthy")]) == 0
    again = (out / "healthy" / "report.html").read_text()
    assert [line for line in again.splitlines() if "report made" not in line] == [
        line for line in report.splitlines() if "report made" not in line
    ]
    down = "postgresql://rig:secret@127.0.0.1:1/ramprig"
    assert main(["report", str(out / "healthy"), "--history", down]) == 0
    without = (out / "healthy" / "report.html").read_text()
    assert "History of this drive" not in without and "secret" not in without
    assert "the report has no history section" in without
    assert main(["history", "--out", str(out)]) == 0
    listing = capsys.readouterr().out
    assert listing.count("(baseline)") == 1 and "halted" in listing


# -- many writers -------------------------------------------------------------------------


def synthetic_campaign(writer: str, k: int) -> tuple[dict, list[dict]]:
    """A campaign row whose figures say who wrote it, so mixed rows show."""
    campaign = {
        "uid": f"{writer}-{k:04d}", "drive_id": f"drive-{writer}", "drive_name": writer,
        "bench": "b", "folder": f"/f/{writer}/{k}", "host": "h",
        "started_utc": f"2026-12-15T00:{k // 60:02d}:{k % 60:02d}.000000+00:00",
        "finished_utc": "2026-12-15T01:00:00.000000+00:00", "config_hash": "0" * 64,
        "status": "ok", "halted": "", "versions": {"ramprig": "test"},
    }  # fmt: skip
    speeds = [
        {"line_speed_m_min": v, "status": "ok", "reason": "", "order": 2,
         "gain": 0.9 + k * 1e-4, "t_eq_s": float(sum(map(ord, writer))) + v,
         "a": [1.0, 0.1, float(k)], "usable": True}
        for v in (15.0, 30.0, 60.0)
    ]  # fmt: skip
    return campaign, speeds


WRITER = """
import sys
sys.path.insert(0, {tests!r})
from test_history import synthetic_campaign
from rig.io.history_db import HistoryDB
url, writer, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
with HistoryDB(url) as db:
    for k in range(n):
        db.store(*synthetic_campaign(writer, k))
        db.store(*synthetic_campaign("shared", k))  # every writer stores these too
"""


def concurrent_writers(url: str, writers: int, per_writer: int) -> None:
    script = WRITER.format(tests=str(Path(__file__).parent))
    args = [[sys.executable, "-c", script, url, f"w{i}", str(per_writer)] for i in range(writers)]
    procs = [subprocess.Popen(a, stderr=subprocess.PIPE, text=True) for a in args]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-2000:]
    with HistoryDB(url) as db:
        stored = db.campaigns()
    expected = {f"w{i}-{k:04d}" for i in range(writers) for k in range(per_writer)}
    expected |= {f"shared-{k:04d}" for k in range(per_writer)}
    uids = [c.uid for c in stored]
    assert len(uids) == len(set(uids)) == len(expected) and set(uids) == expected
    for c in stored:  # none mixed: each campaign's speeds are those its uid was written with
        writer, k = c.uid.rsplit("-", 1)
        _, speeds = synthetic_campaign(writer, int(k))
        assert [s["t_eq_s"] for s in c.speeds] == [s["t_eq_s"] for s in speeds], c.uid
        assert [s["a"] for s in c.speeds] == [tuple(s["a"]) for s in speeds]


def test_two_rigs_writing_one_sqlite_file_lose_nothing(tmp_path) -> None:
    concurrent_writers(f"sqlite:///{tmp_path / 'shared.sqlite'}", writers=2, per_writer=40)


def rig_campaigns_at_once(tmp_path: Path, rigs: int, history: str | None) -> list[str]:
    """``rigs`` rig campaign processes started together (one 30 m/min run each, no report),
    all into one history; their campaign ids, from their folders."""
    config = tmp_path / "bench.toml"
    text = (Path(__file__).parent.parent / "configs" / "bench.toml").read_text()
    text = text.replace("report = true", "report = false")
    text = text.replace('path = "plant/flying_saw.toml"', f'path = "{DEFAULT_PLANT}"')
    config.write_text(text)
    out = tmp_path / "logs"
    rig = str(Path(sys.executable).parent / "rig")
    extra = ["--history", history] if history else []
    procs = [
        subprocess.Popen([rig, "campaign", str(config), "--out", str(out), "--name", f"rig{i}",
                          "--line-speeds", "30", "--quiet", *extra],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for i in range(rigs)
    ]  # fmt: skip
    for proc in procs:
        stdout, stderr = proc.communicate(timeout=600)
        assert proc.returncode == 0, stderr[-2000:]
        assert "history: stored in" in stdout, stdout[-2000:]
    return [json.loads((out / f"rig{i}" / "campaign.json").read_text())["campaign_id"]
            for i in range(rigs)]  # fmt: skip


def test_two_rig_campaigns_at_once_share_one_sqlite_history(tmp_path) -> None:
    uids = rig_campaigns_at_once(tmp_path, 2, None)
    with open_history(f"sqlite:///{tmp_path / 'logs' / 'history.sqlite'}") as db:
        stored = db.campaigns()
    assert sorted(c.uid for c in stored) == sorted(uids)
    assert all(len(c.speeds) == 1 and c.speeds[0]["status"] == "ok" for c in stored)


@pytest.fixture
def postgres_url() -> str:
    if not POSTGRES_URL:
        if os.environ.get("RAMPRIG_REQUIRE_POSTGRES") == "1":
            pytest.fail("RAMPRIG_REQUIRE_POSTGRES=1 but RAMPRIG_POSTGRES_URL is not set")
        pytest.skip(HOW_TO_POSTGRES)
    try:
        HistoryDB(POSTGRES_URL, connect_timeout_s=5).close()
    except HistoryError as exc:
        if os.environ.get("RAMPRIG_REQUIRE_POSTGRES") == "1":
            pytest.fail(f"RAMPRIG_REQUIRE_POSTGRES=1 but {exc}")
        pytest.skip(f"{exc}; {HOW_TO_POSTGRES}")
    return POSTGRES_URL


def _fresh_database(url: str) -> None:
    import sqlalchemy as sa

    from rig.io.history_db import database_url

    engine = sa.create_engine(database_url(url, Path("unused")))
    with engine.begin() as conn:
        for table in ("speeds", "campaigns", "baselines", "ramprig_schema"):
            conn.execute(sa.text(f"DROP TABLE IF EXISTS {table} CASCADE"))
    engine.dispose()


@pytest.mark.postgres
def test_four_rigs_writing_one_postgres_lose_nothing(postgres_url) -> None:
    from rig.io.history_db import database_url

    _fresh_database(postgres_url)
    concurrent_writers(database_url(postgres_url, Path("unused")), writers=4, per_writer=30)


@pytest.mark.postgres
def test_four_rig_campaigns_at_once_on_postgres(postgres_url, tmp_path) -> None:
    _fresh_database(postgres_url)
    uids = rig_campaigns_at_once(tmp_path, 4, postgres_url)
    with HistoryDB(postgres_url) as db:
        stored = db.campaigns()
    assert sorted(c.uid for c in stored) == sorted(uids)
    assert all(len(c.speeds) == 1 and c.speeds[0]["status"] == "ok" for c in stored)


@pytest.mark.postgres
def test_a_campaign_and_its_drift_on_postgres(history, postgres_url, capsys) -> None:
    out, runs = history
    _fresh_database(postgres_url)
    for name in ("base", "same", "worn"):
        assert main(["history", "sync", str(runs[name].folder), "--history", postgres_url]) == 0
    assert main(["history", "--history", postgres_url, "--drift"]) == 3
    assert "DRIFT" in capsys.readouterr().out
    b = dataclasses.replace(bench(line_speeds_m_min=(30.0,), report=False))
    result = run_campaign(b, out, name="pg", progress=None, history_url=postgres_url)
    assert result.history is not None and result.history.stored, result.history


def _rule_campaign(uid: str, t_eq_s: float, rule: str | None) -> tuple[dict, list[dict]]:
    campaign, _ = synthetic_campaign("rule", 0)
    campaign |= {"uid": uid, "drive_id": "drive-rule", "started_utc": f"2026-12-1{len(uid)}"
                 "T00:00:00.000000+00:00", "feedback_read": rule}  # fmt: skip
    speeds = [{"line_speed_m_min": 60.0, "status": "ok", "reason": "", "order": 2,
               "gain": 0.98, "gain_std": 2e-4, "t_eq_s": t_eq_s, "t_eq_std_s": 1e-4,
               "ramp_time_s": 0.35, "a": [1.0, 0.1, 0.01], "usable": True}]  # fmt: skip
    return campaign, speeds


def test_a_campaign_read_by_another_feedback_rule_is_not_compared(tmp_path) -> None:
    """One cycle of T_eq (5 ms, 5 mm at the cut at 60 m/min) is what a change of the
    feedback rule alone makes of an unchanged drive (a CANopen drive read after the cycle
    before ramprig knew better, then at SYNC): such a campaign is not compared with its
    baseline, and says why. The same figures read by one rule are a drift."""
    from rig.app.config import HistoryConfig
    from rig.app.console import to_text
    from rig.app.history import against_baseline
    from rig.app.history_view import drift_view

    with HistoryDB(f"sqlite:///{tmp_path / 'h.sqlite'}") as db:
        db.store(*_rule_campaign("b", 0.136, None))  # stored before the history kept the rule
        db.store(*_rule_campaign("ss", 0.131, "after_cycle"))
        db.store(*_rule_campaign("sss", 0.131, "at_sync"))
        base, same_rule, other_rule = db.campaigns("drive-rule")
    assert base.feedback_read is None and other_rule.feedback_read == "at_sync"
    drifted = against_baseline(same_rule, base, HistoryConfig())
    assert drifted is not None and drifted.alarm and not drifted.note
    (s,) = drifted.speeds
    assert s.compared and s.d_t_eq_s == pytest.approx(-0.005)
    kept = against_baseline(other_rule, base, HistoryConfig())
    assert kept is not None and not kept.alarm and not kept.speeds[0].compared
    text = to_text(drift_view(kept, base, other_rule))
    assert (
        "not compared with the baseline: its feedback sampled at each SYNC, the baseline's "
        "measured at the end of each cycle" in " ".join(text.split())
    )


def test_the_schema_before_the_feedback_rule_is_upgraded(tmp_path) -> None:
    """A version-2 history with a campaign in it: opened, it gains the column, and the old
    campaign reads as read after the cycle (as every campaign then was)."""
    import sqlalchemy as sa

    from rig.app.history import stored_feedback_read

    url = f"sqlite:///{tmp_path / 'v2.sqlite'}"
    engine = sa.create_engine(url)
    with engine.begin() as conn:
        conn.execute(sa.text(
            "CREATE TABLE campaigns (seq INTEGER PRIMARY KEY, uid VARCHAR(64) NOT NULL UNIQUE, "
            "drive_id VARCHAR(200) NOT NULL, drive_name VARCHAR(200) NOT NULL, bench TEXT NOT "
            "NULL, folder TEXT NOT NULL, host TEXT NOT NULL, started_utc TEXT NOT NULL, "
            "finished_utc TEXT NOT NULL, config_hash TEXT NOT NULL, status TEXT NOT NULL, "
            "halted TEXT NOT NULL, versions TEXT NOT NULL)"))  # fmt: skip
        conn.execute(
            sa.text(
                "INSERT INTO campaigns VALUES (1, 'old', 'd', 'd', 'b', 'f', 'h', "
                "'2026-01-01T00:00:00+00:00', '2026-01-01T00:00:00+00:00', '0', 'ok', '', '{}')"
            )
        )
        MIGRATIONS[0](conn)  # the rest of version 1 (the speeds), then version 2
        MIGRATIONS[1](conn)
        conn.execute(sa.text("INSERT INTO ramprig_schema VALUES (2)"))
    engine.dispose()
    with HistoryDB(url) as db:
        assert db.version == 3
        (old,) = db.campaigns()
    assert old.feedback_read is None and stored_feedback_read(old) == "after_cycle"
