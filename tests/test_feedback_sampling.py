"""When the drive measured the velocity its answer to SYNC k carries (``[drive]
feedback_sampled``): at that SYNC, as CiA 301 samples a synchronous TPDO, or after the cycle
the SYNC began. The record must read each drive by its own rule; read by the other, a model
is one cycle too slow or too fast, and the cut controller's advance with it.

The oracle is the plant itself: a noise-free W(s) = 1/(a_2 s^2 + a_1 s + a_0), whose
equivalent lag a_1/a_0 is 0.300 s and whose dead time is zero.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ramprig_configs.device import DriveConfig
from ramprig_configs.tomlconfig import ConfigError, from_table
from rig.app.campaign import run_campaign
from rig.app.config import CampaignConfig
from rig.app.offline import identify_path
from rig.app.runfiles import RESULT_FILE
from rig.cli import main
from rig.core.driver import Driver, Phase
from tests.conftest import bench, linear_plant

A = (1.0, 0.3, 0.02)
T_EQ_S = A[1] / A[0]
CYCLE_S = 0.005
RULES = ("after_cycle", "at_sync")


def _campaign(tmp_path: Path, drive: DriveConfig, name: str):
    cfg = bench(linear_plant(tmp_path, A), drive=drive, line_speeds_m_min=(30.0,),
                hold_before_s=0.2, ident={"tail_tolerance": 1e-2})  # fmt: skip
    run = run_campaign(cfg, tmp_path / name, progress=None).runs[0]
    assert run.outcome.status == "ok", run.outcome.reason
    return run


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory):
    """One lockstep run per protocol and rule, the simulated drive sampling as [drive] says."""
    out = tmp_path_factory.mktemp("sampling")
    return {
        (protocol, rule): _campaign(
            out, DriveConfig(protocol=protocol, feedback_sampled=rule), f"{protocol}_{rule}"
        )
        for protocol in ("dbc", "canopen")
        for rule in RULES
    }


@pytest.mark.parametrize("protocol", ["dbc", "canopen"])
def test_a_drive_read_by_its_own_rule_gives_the_same_record(runs, protocol: str) -> None:
    """The two drives measure the same velocities at the same instants, one cycle apart in
    their answers: read each by its rule, the records are the same samples, and the model
    is the plant's (T_eq 0.300 s, no dead time)."""
    late, at_sync = runs[(protocol, "after_cycle")], runs[(protocol, "at_sync")]
    assert len(at_sync.record) == len(late.record)
    np.testing.assert_allclose(at_sync.record.t_s, late.record.t_s, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(at_sync.record.u, late.record.u)
    np.testing.assert_allclose(at_sync.record.y, late.record.y, rtol=0, atol=1e-12)
    for run in (late, at_sync):
        assert run.ident.t_eq_s == pytest.approx(T_EQ_S, abs=2e-4)
        assert run.ident.delay_s < 1e-3


@pytest.mark.parametrize("protocol", ["dbc", "canopen"])
def test_a_drive_read_by_the_other_rule_is_one_cycle_off(runs, protocol: str) -> None:
    """The same logs, re-read offline with the other rule: a drive that sampled at SYNC,
    read as if after the cycle, comes out one cycle slower (the 5 mm at the cut at 60 m/min
    of the README); one that answered after the cycle, read as sampled at SYNC, ahead of the
    plant (a response that leads its input, which no all-pole model with a dead time of 0 or
    more fits exactly: most of a cycle ahead, not all)."""
    slow, _, _ = identify_path(runs[(protocol, "at_sync")].folder, CampaignConfig(),
                               feedback_sampled="after_cycle")  # fmt: skip
    assert slow.t_eq_s == pytest.approx(T_EQ_S + CYCLE_S, abs=3e-4)
    fast, _, _ = identify_path(runs[(protocol, "after_cycle")].folder, CampaignConfig(),
                               feedback_sampled="at_sync")  # fmt: skip
    assert T_EQ_S - CYCLE_S - 3e-4 <= fast.t_eq_s <= T_EQ_S - 0.7 * CYCLE_S
    assert fast.delay_s == 0.0


@pytest.mark.parametrize("protocol", ["dbc", "canopen"])
def test_offline_reads_the_rule_the_run_was_recorded_with(runs, protocol: str) -> None:
    """The run folder keeps the rule as the run resolved it; a bare log takes the
    protocol's default (CANopen: at SYNC) unless told."""
    for rule in RULES:
        run = runs[(protocol, rule)]
        doc = json.loads((run.folder / RESULT_FILE).read_text())
        assert doc["config"]["drive"]["feedback_sampled"] == rule
        offline, _, _ = identify_path(run.folder, CampaignConfig())
        assert offline.model.a == run.ident.model.a
    default = DriveConfig(protocol=protocol).sampling
    assert default == ("at_sync" if protocol == "canopen" else "after_cycle")
    run = runs[(protocol, default)]
    log = run.folder / "frames.blf"
    result, _, _ = identify_path(log, CampaignConfig(), drive=DriveConfig(protocol=protocol))
    assert result.model.a == run.ident.model.a


def test_a_run_from_before_the_setting_is_read_after_the_cycle(runs, tmp_path: Path) -> None:
    """Every record before the setting was read after the cycle, CANopen's too: a result
    file without the key re-identifies as it was identified then."""
    run = runs[("canopen", "after_cycle")]
    folder = tmp_path / "old_run"
    folder.mkdir()
    for item in run.folder.iterdir():
        (folder / item.name).write_bytes(item.read_bytes())
    doc = json.loads((folder / RESULT_FILE).read_text())
    del doc["config"]["drive"]["feedback_sampled"]
    (folder / RESULT_FILE).write_text(json.dumps(doc))
    offline, _, _ = identify_path(folder, CampaignConfig())
    assert offline.model.a == run.ident.model.a


def test_the_settling_check_never_sees_an_answer_that_has_not_come(tmp_path: Path) -> None:
    """Sampled at SYNC, the answer that carries cycle k's velocity comes with SYNC k + 1:
    each record the hold's check was given ends where the answers so far end, and holds
    the samples of the final record (no sample made up at its end)."""
    drive = DriveConfig(feedback_sampled="at_sync")
    cfg = bench(linear_plant(tmp_path, A), drive=drive, line_speeds_m_min=(30.0,),
                hold_before_s=0.2, ident={"tail_tolerance": 1e-2})  # fmt: skip
    seen = []

    def hook(driver: Driver) -> None:
        # After cycle k's answers: the record the next tick's check is given.
        if driver.phase is Phase.HOLD:
            seen.append(driver.recorder.record(until=driver.cycle))

    run = run_campaign(cfg, tmp_path / "out", progress=None, on_cycle=hook).runs[0]
    assert run.outcome.status == "ok" and len(seen) > 100
    final = run.record
    for part in seen:
        n = len(part)
        np.testing.assert_array_equal(part.y, final.y[:n])
        np.testing.assert_array_equal(part.t_s, final.t_s[:n])


def test_a_rule_that_does_not_exist_is_refused_with_its_choices() -> None:
    with pytest.raises(ConfigError, match=r"drive.feedback_sampled: 'sync' is not one of"):
        from_table(DriveConfig, {"feedback_sampled": "sync"}, "bench.toml: drive")


def test_a_csv_record_refuses_the_frame_options(tmp_path: Path, capsys) -> None:
    path = tmp_path / "r.csv"
    path.write_text("t,u,y\n0,0,0\n0.1,1,0.5\n0.2,1,0.9\n")
    assert main(["identify", str(path), "--feedback-sampled", "at_sync"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--feedback-sampled reads CAN frames" in err


def test_a_campaign_from_before_the_setting_resumes_by_the_rule_it_ran_by(
    runs, tmp_path: Path
) -> None:
    """Its snapshot has no feedback_sampled: its runs were all read after the cycle, CANopen's
    too, and the rest of the campaign is read so (and, on the virtual bus, simulated so)."""
    from rig.app.resume import CAMPAIGN_FILE, load_snapshot

    campaign = runs[("canopen", "at_sync")].folder.parent
    doc = json.loads((campaign / CAMPAIGN_FILE).read_text())
    assert load_snapshot(campaign).drive.sampling == "at_sync"
    del doc["drive"]["feedback_sampled"]
    (tmp_path / CAMPAIGN_FILE).write_text(json.dumps(doc))
    assert load_snapshot(tmp_path).drive.sampling == "after_cycle"


def test_rig_identify_says_how_it_read_the_feedback(runs, capsys) -> None:
    """A wrong rule is a model a cycle off and nothing else to see: the output says which
    rule read the log, in the table's source line and in the JSON."""
    run = runs[("canopen", "at_sync")]
    log = str(run.folder / "frames.blf")
    eds = str(Path(__file__).parent.parent / "configs" / "drive.eds")
    assert main(["identify", log, "--eds", eds]) == 0
    assert "feedback frames sampled at each SYNC)" in capsys.readouterr().out
    assert main(["identify", log, "--eds", eds, "--feedback-sampled", "after_cycle", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["feedback_read"] == "after_cycle" and doc["a"] != list(run.ident.model.a)
