"""Faults, safety and bad input: no data lost, no drive left moving, never a traceback."""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import signal
from pathlib import Path

import can
import numpy as np
import pytest
from conftest import DEFAULT_PLANT, bench
from faultfuzz import BLIND, draw, fuzz
from faultmatrix import (
    CASES,
    DISK_SIZES_KIB,
    SIGNAL_AGAIN_S,
    FaultCase,
    run_case,
    run_disk_full,
    run_failed_resume,
    run_halted_resume,
    run_refusals,
    run_second_rig,
    run_sigkill,
    run_signal,
)
from hypothesis import HealthCheck, given, settings
from strategies import records

import ident
from ident import IdentError
from rig.app.campaign import run_campaign
from rig.cli import main

ROOT = Path(__file__).parent.parent
_channels = itertools.count()


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_fault_matrix(case: FaultCase, tmp_path: Path) -> None:
    row = run_case(case, tmp_path, channel=f"test_faults_{next(_channels)}")
    assert row.held, row.why
    assert row.drive.startswith("at rest, disabled")
    assert row.frames_kept == row.frames_logged


@pytest.mark.parametrize("seed", [11, 12])
def test_random_fault_combinations_keep_every_rule(seed: int, tmp_path: Path) -> None:
    """A short draw of ``bench/fault_fuzz.py`` (its long one: 1500 runs): 1 to 3 faults at a
    time, any speed, either protocol; every run ends with the drive at rest and disabled,
    Enable low at 0 last on the bus, its log whole, both end stops clear."""
    result = fuzz(tmp_path, 25, seed)
    assert not result.broken, "\n".join(result.broken)
    assert sum(result.tally.values()) == 25


def test_random_fault_combinations_keep_every_rule_on_the_wall_clock(tmp_path: Path) -> None:
    """The same rules on the realtime clock, where the settling checks run on their worker
    thread beside the loop: seed 20's first four draws hold a second master, a settling
    check that raises there and a refused send, on either protocol (``bench/fault_fuzz.py
    --clock realtime``: 100 runs)."""
    result = fuzz(tmp_path, 4, 20, clock="realtime")
    assert not result.broken, "\n".join(result.broken)
    assert sum(result.tally.values()) == 4


def test_the_fuzz_draws_combinations_and_leaves_out_the_blind_ones() -> None:
    """What the draw gives: sometimes several faults and every protocol and speed, never a
    pair the bus cannot show (the draw is what the rules are asked of)."""
    import random

    rng = random.Random(5)
    cases = [draw(rng, k) for k in range(300)]
    assert {c.protocol for c in cases} == {"dbc", "canopen"}
    assert {c.campaign["line_speeds_m_min"] for c in cases} == {(6.0,), (30.0,), (96.0,)}
    sizes = {c.name.count(",") + 1 for c in cases}
    assert sizes == {1, 2, 3}
    for c in cases:
        names = set(c.name.split(": ", 1)[1].split(", "))
        assert not all(side & names for side in BLIND), c.name


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=lambda s: s.name)
def test_stop_signals_bring_the_drive_to_rest(sig: signal.Signals, tmp_path: Path) -> None:
    row = run_signal(tmp_path, sig)
    assert row.held, row.why


def test_a_stream_of_stop_signals_still_brings_the_drive_to_rest(tmp_path: Path) -> None:
    """SIGTERM mid-ramp, then again every 2 ms until the rig exits: every wait of the stop
    is interrupted, and none may hang (a receive queue that did hung the rig with the
    carriage enabled)."""
    row = run_signal(tmp_path, signal.SIGTERM, every_s=SIGNAL_AGAIN_S)
    assert row.held, row.why


def test_a_second_rig_on_the_campaign_folder_is_refused(tmp_path: Path) -> None:
    row = run_second_rig(tmp_path)
    assert row.held, row.why


@pytest.mark.parametrize("size_kib", DISK_SIZES_KIB)
def test_a_full_disk_never_hangs_and_loses_no_run(size_kib: int, tmp_path: Path) -> None:
    row = run_disk_full(tmp_path, size_kib)
    if row.why and row.why[0].startswith(("no tmpfs", "no unshare")):
        pytest.skip(f"{row.why[0]} (needs root or user namespaces; CI has them)")
    assert row.held, row.why


def test_a_failed_resume_keeps_what_existed(tmp_path: Path) -> None:
    row = run_failed_resume(tmp_path)
    assert row.held, row.why


def test_refused_before_any_frame(tmp_path: Path) -> None:
    rows = run_refusals(tmp_path)
    assert [r.fault for r in rows] == [
        "negative line speed",
        "run longer than the travel",
        "second master on the bus at the start",
    ]
    for row in rows:
        assert row.held, (row.fault, row.why)


def test_sigkill_then_resume_keeps_finished_runs(tmp_path: Path) -> None:
    row = run_sigkill(tmp_path)
    assert row.held, row.why


def test_resume_refuses_what_is_not_a_campaign(tmp_path: Path, capsys) -> None:
    assert main(["campaign", "--resume", str(tmp_path)]) == 2
    assert "not a campaign folder" in capsys.readouterr().err
    assert main(["campaign", "cfg.toml", "--resume", str(tmp_path)]) == 2
    assert "drop CONFIG" in capsys.readouterr().err


def test_a_campaign_the_rig_halted_resumes_only_acknowledged(tmp_path: Path) -> None:
    row = run_halted_resume(tmp_path)
    assert row.held, row.why


def test_a_real_drive_the_rig_halted_is_refused_until_acknowledged(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    """A drive on a real bus keeps its fault between campaigns, so the rig's halt is marked
    for it (``rig.io.halts``; here the simulated drive is taken for a real one, its mark a
    file of the test's). The next campaign, a new one, is refused before any frame or
    folder until --acknowledge, which clears the mark; a person's own stop marks nothing."""
    import rig.app.campaign as campaign_module
    import rig.app.embedded as embedded
    from rig.io.halts import HaltMark

    mark = HaltMark(tmp_path / "state" / "mark.json")
    monkeypatch.setattr(campaign_module, "halt_mark", lambda bench: mark)
    monkeypatch.setattr(embedded, "halt_mark", lambda bench: mark)  # rig campaign --plan's
    plant = tmp_path / "frozen.toml"
    plant.write_text(DEFAULT_PLANT.read_text() + "\n[faults]\nfrozen_feedback_at_s = 0.8\n")
    out = tmp_path / "out"
    args = ["campaign", "--out", str(out), "--line-speeds", "30", "--quiet", "--no-history"]
    assert main([*args, "--plant", str(plant), "--name", "a"]) == 1
    said = capsys.readouterr().err
    assert said.strip().endswith("the next campaign on this drive runs with --acknowledge")
    halt = mark.read()
    assert halt is not None and halt.reason.startswith("the drive's rest was not confirmed")
    assert halt.folder == str((out / "a").resolve())
    assert main([*args, "--plant", str(DEFAULT_PLANT), "--plan"]) == 0  # sends nothing, says so
    assert "the campaign runs only with --acknowledge" in capsys.readouterr().out
    # The cause cleared (the default drive again), but not said to be: refused.
    assert main([*args, "--plant", str(DEFAULT_PLANT), "--name", "b"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the rig halted the last campaign on this drive" in err
    assert "--acknowledge" in err and not (out / "b").exists()
    assert main([*args, "--plant", str(DEFAULT_PLANT), "--name", "b", "--acknowledge"]) == 0
    assert mark.read() is None and (out / "b" / "01_30mpm" / "result.json").exists()
    # The halted campaign resumed with nothing left to run: its halt stays in its summary
    # (and its error line), and the drive, acknowledged since, is not marked again.
    halted_before = json.loads((out / "a" / "summary.json").read_text())["halted"]
    assert main(["campaign", "--resume", str(out / "a")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("nothing left to run: each of the campaign's 1 line speed(s)")
    assert "error: the campaign stopped after the 30 m/min run (underspeed)" in err
    assert json.loads((out / "a" / "summary.json").read_text())["halted"] == halted_before
    assert halted_before.startswith("the drive's rest was not confirmed")
    assert mark.read() is None
    stopped = campaign_module.CampaignResult(out / "c", [], [], stopped_by=2,
                                             halted="stopped by SIGINT")  # fmt: skip
    campaign_module._mark_halt(stopped, bench())
    assert mark.read() is None


def test_a_halt_mark_that_cannot_be_read_still_stands(tmp_path: Path) -> None:
    from rig.io.halts import Halt, HaltMark

    mark = HaltMark(tmp_path / "halted" / "socketcan-can0-node1.json")
    assert mark.read() is None
    assert mark.write(Halt("the drive's rest was not confirmed", "logs/c", "2026-12-17")) is None
    assert mark.read() == Halt("the drive's rest was not confirmed", "logs/c", "2026-12-17")
    mark.path.write_text("{not json")
    broken = mark.read()
    assert broken is not None and "cannot be read" in broken.reason
    mark.clear()
    assert mark.read() is None
    assert HaltMark.for_drive("socketcan", "can0", 1).path.name == "socketcan-can0-node1.json"


def test_a_halt_is_the_rig_s_unless_a_signal_stopped_it(tmp_path: Path) -> None:
    """summary.json's stopped_by says whose stop it was; a summary from before it has
    only the words, and a person's stop reads "stopped by SIG..."."""
    from rig.app.summary import halt_to_clear

    def summary(doc: dict) -> Path:
        folder = tmp_path / str(len(list(tmp_path.iterdir())))
        folder.mkdir()
        (folder / "summary.json").write_text(json.dumps({"runs": [], **doc}))
        return folder

    rest = "the drive's rest was not confirmed"
    assert halt_to_clear(summary({"halted": rest, "stopped_by": None})) == rest
    assert halt_to_clear(summary({"halted": "stopped by SIGINT", "stopped_by": 2})) is None
    assert halt_to_clear(summary({"halted": None, "stopped_by": None})) is None
    assert halt_to_clear(summary({"halted": rest})) == rest  # before stopped_by
    assert halt_to_clear(summary({"halted": "stopped by SIGTERM"})) is None
    assert halt_to_clear(tmp_path / "nothing") is None  # killed before its summary


# -- ident on arbitrary records: a result or a typed error, nothing else --------------------


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(records())
def test_ident_ends_in_a_result_or_a_typed_error(rec) -> None:
    t, u, y = rec
    try:
        result = ident.identify(ident.Record(t, u, y))
    except IdentError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert all(np.isfinite(result.model.a))
    assert result.model.is_stable()


# -- bad log files for rig identify -------------------------------------------------------


@pytest.fixture(scope="module")
def good_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("good")
    plant = out / "plant.toml"
    plant.write_text('kind = "linear"\na = [1.0, 0.2, 0.01]\n')
    assert main(["run", "--line-speed", "30", "--plant", str(plant), "--out", str(out),
                 "--name", "c", "--quiet"]) == 0  # fmt: skip
    return out / "c" / "01_30mpm"


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda run, p: p.write_bytes(b""), "no ramp run|cannot read|damaged"),
        (
            lambda run, p: p.write_bytes((run / "frames.blf").read_bytes()[:300]),
            "no ramp run|damaged",
        ),
        (lambda run, p: p.write_bytes(os.urandom(5000)), "damaged|cannot read|no ramp run"),
    ],
    ids=["empty", "truncated", "garbage"],
)
def test_damaged_logs_are_one_line_errors(good_run: Path, tmp_path: Path, capsys, make, message):
    log = tmp_path / "frames.blf"
    make(good_run, log)
    assert main(["identify", str(log)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
    import re

    assert re.search(message, err), err


def _raises_when_read(path: Path) -> bool:
    try:
        with can.LogReader(str(path)) as reader:
            for _ in reader:
                pass
    except Exception:
        return True
    return False


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_a_log_cut_off_mid_frame_identifies_what_it_holds(
    good_run: Path, tmp_path: Path, capsys, suffix: str
) -> None:
    """A writer killed mid-frame: the log is read up to the damage, the run's record is in
    it whole, and the model is the campaign's; a reader that meets the damage says so."""
    source = good_run / "frames.blf"
    log = tmp_path / f"frames{suffix}"
    if suffix == ".blf":
        data = source.read_bytes()
        # Cut inside an object of the last container but one, where python-can's reader
        # notices (a cut between containers just ends the file early).
        cut = next(
            n
            for n in range(int(len(data) * 0.95), int(len(data) * 0.8), -7)
            if (log.write_bytes(data[:n]) or True) and _raises_when_read(log)
        )
        log.write_bytes(data[:cut])
    else:  # the same frames as text, cut mid-line and followed by garbage
        whole = tmp_path / f"whole{suffix}"
        with can.LogReader(str(source)) as reader, can.Logger(str(whole)) as out:
            for frame in reader:
                out(frame)
        data = whole.read_bytes()
        log.write_bytes(data[: int(len(data) * 0.95)] + b"\x00garbage")
    assert main(["identify", str(log), "--json"]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    reference = json.loads((good_run / "result.json").read_text())["identification"]
    assert doc["a"] == reference["a"]
    if suffix == ".blf":
        assert captured.err.startswith("warning: ") and "ends damaged" in captured.err


def test_wrong_dbc_and_another_node(good_run: Path, tmp_path: Path, capsys) -> None:
    dbc = tmp_path / "other.dbc"
    dbc.write_text(
        'VERSION ""\n\nBU_: A\n\nBO_ 16 Other: 1 A\n SG_ X : 0|8@1+ (1,0) [0|255] "" A\n'
    )
    assert main(["identify", str(good_run / "frames.blf"), "--dbc", str(dbc)]) == 2
    assert "not the drive's DBC" in capsys.readouterr().err
    assert main(["identify", str(good_run / "frames.blf"), "--node-id", "7"]) == 2
    assert "no ramp run of node 7" in capsys.readouterr().err


# -- security ----------------------------------------------------------------------------


def test_names_never_escape_the_output_folder(tmp_path: Path) -> None:
    out = tmp_path / "out"
    plant = tmp_path / "plant.toml"
    plant.write_text('kind = "linear"\na = [1.0, 0.2, 0.01]\n')
    argv = ["run", "--line-speed", "30", "--plant", str(plant), "--out", str(out), "--quiet"]
    assert main([*argv, "--name", "../../escape"]) == 0
    made = [p for p in tmp_path.rglob("result.json")]
    assert made and all(out in p.parents for p in made)
    assert not (tmp_path.parent / "escape").exists()


def test_no_pickle_or_eval_in_the_code() -> None:
    for path in itertools.chain(
        *(ROOT.joinpath(p).rglob("*.py") for p in ("ident", "rig", "plant_sim"))
    ):
        text = path.read_text()
        for word in ("import pickle", "eval(", "exec("):
            assert word not in text, f"{path}: {word}"


def test_offline_refuses_what_the_campaign_refused(tmp_path: Path) -> None:
    """One record rule: a run the campaign did not identify (20% of its feedback dropped)
    is not identified from its folder either, for the same reason."""
    from faultmatrix import CASES

    from rig.app.config import CampaignConfig
    from rig.app.offline import LogFileError, identify_path

    case = next(c for c in CASES if c.name == "feedback dropped 20%")
    row = run_case(case, tmp_path, channel=f"test_faults_{next(_channels)}")
    assert row.status == "failed" and "feedback samples missing" in row.reason
    with pytest.raises(LogFileError) as refused:
        identify_path(tmp_path / "run", CampaignConfig())
    assert row.reason in str(refused.value)


@pytest.mark.parametrize(
    ("name", "said"),
    [
        ("drive emergency 0x5000", "emergency 0x5000"),
        ("drive reboots mid-run", "a reboot"),
        ("canopen: EMCY 0x5000", "emergency 0x5000"),
        ("canopen: drive goes to NMT Stopped mid-ramp", "NMT state"),
    ],
)
def test_a_bare_log_of_an_aborted_run_is_not_identified_either(
    tmp_path: Path, name: str, said: str
) -> None:
    """The campaign aborted the run mid-ramp on what the drive reported: its log alone,
    without the run's result.json (a log sent for analysis), is refused for the same reason,
    read from its frames. Before, it was identified as if the run had gone well."""
    from faultmatrix import CASES

    from rig.app.config import CampaignConfig
    from rig.app.offline import LogFileError, drive_settings, identify_path, run_document

    case = next(c for c in CASES if c.name == name)
    row = run_case(case, tmp_path, channel=f"test_faults_{next(_channels)}")
    assert row.status == "aborted" and row.held, row.why
    drive = drive_settings(tmp_path / "run", run_document(tmp_path / "run"))
    with pytest.raises(LogFileError) as refused:
        identify_path(tmp_path / "run" / "frames.blf", CampaignConfig(), drive=drive,
                      folder=tmp_path / "run")  # fmt: skip
    text = str(refused.value)
    assert said in text and "in the record" in text and "not identified" in text, text


def test_what_the_drive_reports_after_the_record_is_said_and_the_record_stands(
    tmp_path: Path, capsys
) -> None:
    """An emergency after the hold settled (the ramp-down, at rest): the campaign aborted
    the run, but its record was whole. Its log is identified, with a warning that says what
    came and when; the same as a run without it to the model."""
    plant = tmp_path / "late.toml"
    plant.write_text(DEFAULT_PLANT.read_text() + "\n[faults]\nemergency_at_s = 2.2\n")
    b = bench(plant, line_speeds_m_min=(6.0,), report=False)
    result = run_campaign(dataclasses.replace(b, history=dataclasses.replace(b.history,
                          enabled=False)), tmp_path, name="c", progress=None)  # fmt: skip
    (run,) = result.runs
    assert run.outcome.status == "aborted" and "0x5000" in run.outcome.reason
    log = run.folder / "frames.blf"
    assert main(["identify", str(log), "--json"]) == 0
    out, err = capsys.readouterr()
    assert "emergency 0x5000" in err and "after the record" in err and err.count("\n") == 1
    clean = run_campaign(bench(line_speeds_m_min=(6.0,), report=False), tmp_path / "clean",
                         name="c", progress=None)  # fmt: skip
    a = json.loads(out)["a"]
    np.testing.assert_allclose(a, clean.runs[0].ident.model.a, rtol=1e-9)
