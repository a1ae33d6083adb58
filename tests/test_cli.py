"""``rig identify``: output, JSON, and one-line errors with exit code 2."""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import os
import re
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import control_response, ramp

from rig.cli import main
from rig.errors import RigError

DEFAULT_PLANT = Path(__file__).parents[1] / "configs" / "plant" / "flying_saw.toml"

EXAMPLE = Path(__file__).parents[1] / "examples" / "paper_table1.csv"
TABLE1_ARGS = ["--ramp-time", "0.35", "--input-final", "1.5", "--tail-tolerance", "0.05"]
A2 = (0.5, 1.5, 1.0)


def write_csv(path: Path, header: str, rows: np.ndarray) -> Path:
    path.write_text(header + "\n" + "\n".join(",".join(f"{v:.12g}" for v in r) for r in rows))
    return path


@pytest.fixture
def tuy_csv(tmp_path: Path) -> Path:
    t = np.arange(0.0, 60.0, 0.01)
    u = ramp(t, 0.5, 1.0, start_s=0.5)
    return write_csv(tmp_path / "run.csv", "t,u,y", np.c_[t, u, control_response(A2, t, u)])


def test_table_output_for_the_bundled_example(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["identify", str(EXAMPLE), *TABLE1_ARGS]) == 0
    out = capsys.readouterr().out
    assert "W(s) = 1 / (" in out
    assert "ladder" in out
    assert re.search(r"\n\*\s+2\s", out)  # the chosen order is marked in the ladder


def test_json_output(tuy_csv: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["identify", str(tuy_csv), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for key in ("order", "a", "gain", "wn_rad_s", "zeta", "t_eq_s", "fit_percent", "ramp_time_s"):
        assert key in doc
    assert {"x_final", "y_final", "warnings"} <= doc.keys()
    assert doc["order"] == 2
    np.testing.assert_allclose(doc["a"], A2, rtol=1e-3)
    assert doc["zeta"] == pytest.approx(1.5 / (2 * np.sqrt(0.5)), rel=1e-3)
    assert doc["ramp_time_s"] == pytest.approx(0.5)


def test_columns_by_name_and_dt_without_time(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    t = np.arange(0.0, 60.0, 0.01)
    u = ramp(t, 0.5, 2.0)
    path = write_csv(tmp_path / "x.csv", "cmd,vel", np.c_[u, control_response(A2, t, u)])
    args = ["identify", str(path), "--dt", "0.01", "--input-col", "cmd", "--output-col", "vel"]
    assert main([*args, "--json", "--order", "2", "--max-order", "3"]) == 0
    doc = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(doc["a"], A2, rtol=1e-3)
    assert len(doc["ladder"]) == 3


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["missing.csv"], "no such file"),
        (["{tuy}", "--output-col", "v"], "no column 'v'"),
        (["{tuy}", "--ramp-time", "0.5"], "go together"),
        (["{tuy}", "--max-order", "9"], "max_order"),
        (["{tuy}", "--order", "5"], "order"),
        (["{nan}"], "non-finite"),
        (["{short}"], "at least 8"),
        (["{text}"], "not a number"),
        (["{unsettled}"], "has not settled"),
        (["{negative}"], "sign"),
        (["{empty}"], "empty"),
        (["{tuy}", "--bogus"], "unrecognized"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    args: list[str], match: str, tmp_path: Path, tuy_csv: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    t = np.arange(0.0, 60.0, 0.01)
    u = ramp(t, 0.5, 1.0)
    y = control_response(A2, t, u)
    files = {
        "tuy": tuy_csv,
        "nan": write_csv(tmp_path / "nan.csv", "t,u,y", np.c_[t, u, np.where(t > 9, np.nan, y)]),
        "short": write_csv(tmp_path / "short.csv", "t,u,y", np.c_[t, u, y][:5]),
        "unsettled": write_csv(tmp_path / "uns.csv", "t,u,y", np.c_[t, u, y][:400]),
        "negative": write_csv(tmp_path / "neg.csv", "t,u,y", np.c_[t, u, -y]),
        "empty": tmp_path / "empty.csv",
        "text": tmp_path / "text.csv",
    }
    files["empty"].write_text("")
    files["text"].write_text("t,u,y\n0,0,0\n0.1,x,0\n")
    argv = ["identify", *(a.format(**{k: str(v) for k, v in files.items()}) for a in args)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ")
    assert "\n" not in err and "Traceback" not in err
    assert match in err


def test_help_exits_0(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["identify", "--help"]) == 0
    assert "--ramp-time" in capsys.readouterr().out


def test_debug_shows_the_traceback(tmp_path: Path) -> None:
    with pytest.raises(Exception, match="no such file"):
        main(["--debug", "identify", str(tmp_path / "none.csv")])


@pytest.mark.parametrize(
    "argv",
    [
        ["sim", "--interface", "nosuch-interface", "--duration", "0.1"],
        ["sim", "--interface", "virtual", "--drop", "1.5", "--duration", "0.1"],
        ["sim", "--interface", "virtual", "--node-id", "200", "--duration", "0.1"],
        ["sim", "--plant", "no/such/plant.toml", "--interface", "virtual"],
        ["sim", "--mode", "sometimes"],
    ],
)
def test_sim_bad_options_are_one_line(argv: list[str], capsys: pytest.CaptureFixture) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1


def test_sim_runs_on_the_virtual_bus_and_reports(capsys: pytest.CaptureFixture) -> None:
    assert main(["sim", "--interface", "virtual", "--channel", "cli", "--duration", "0.3"]) == 0
    err = capsys.readouterr().err
    assert "node 1 sync" in err and "commands 0" in err


def test_python_m_plant_sim_is_the_same_command() -> None:
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "plant_sim", "--interface", "virtual", "--drop", "-1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert done.stderr.strip() == "error: --drop -1.0: outside the allowed range [0, 1]"


def test_an_unexpected_exception_is_still_one_line(monkeypatch, capsys) -> None:
    import rig.cli.identify as identify_cmd

    def broken(args):
        raise KeyError("boom")

    monkeypatch.setattr(identify_cmd, "run", broken)  # main builds its parser afresh
    assert main(["identify", "x.csv"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: internal error KeyError") and err.count("\n") == 1


def test_a_socketcan_bus_that_cannot_open_says_what_to_do(tmp_path: Path, capsys) -> None:
    """The kernel's own answer, with what to run: here (no CAN in the kernel) that it has
    none; in the CI's VM (vcan loaded) that there is no such interface."""
    cfg = tmp_path / "bench.toml"
    cfg.write_text('[bus]\ninterface = "socketcan"\nchannel = "nosuch7"\n'
                   "[campaign]\ntravel_m = 3.0\n")  # fmt: skip
    assert main(["campaign", str(cfg), "--out", str(tmp_path), "--no-history"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: cannot open the CAN bus") and err.count("\n") == 1
    assert ("this kernel has no SocketCAN" in err
            or "there is no CAN interface nosuch7 here" in err), err  # fmt: skip
    assert not (tmp_path / "history.sqlite").exists() and not list(tmp_path.glob("2*"))


def test_a_reader_that_went_away_is_no_internal_error(tmp_path: Path) -> None:
    """``rig ... | head``: the pipe's reader closed before the table came. The command
    ends quietly (exit 1, the output lost), neither "internal error" nor the interpreter's
    own traceback when it flushes at exit."""
    import subprocess

    read_end, write_end = os.pipe()
    os.close(read_end)  # closed before the first line: every write fails, deterministically
    try:
        done = subprocess.run(
            [sys.executable, "-c", "import sys; from rig.cli import main; sys.exit(main())",
             "campaign", "--plan"],
            stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=120,
            cwd=Path(__file__).parents[1],
        )  # fmt: skip
    finally:
        os.close(write_end)
    assert done.returncode == 1
    assert done.stderr == ""


# -- bad numbers and bad files ---------------------------------------------------------------


def test_a_utf8_bom_is_accepted(tuy_csv: Path, tmp_path: Path, capsys) -> None:
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + tuy_csv.read_bytes())
    assert main(["identify", str(bom), "--json"]) == 0
    np.testing.assert_allclose(json.loads(capsys.readouterr().out)["a"], A2, rtol=1e-3)


@pytest.mark.parametrize(
    ("delimiter", "decimal"), [(";", ","), ("\t", ","), (";", "."), ("\t", ".")]
)
def test_semicolons_tabs_and_decimal_commas_read_as_the_comma_file(
    tuy_csv: Path, tmp_path: Path, capsys, delimiter: str, decimal: str
) -> None:
    """A spreadsheet's or drive tool's export in a comma locale: "t;u;y" and 0,005."""
    rows = [line.split(",") for line in tuy_csv.read_text().splitlines()]
    other = tmp_path / "locale.csv"
    other.write_text("\n".join(delimiter.join(c.replace(".", decimal) for c in r) for r in rows))
    outputs = []
    for path in (tuy_csv, other):
        assert main(["identify", str(path), "--json"]) == 0
        outputs.append(json.loads(capsys.readouterr().out))
    assert outputs[1]["a"] == outputs[0]["a"]  # the same numbers read: the same model
    np.testing.assert_allclose(outputs[1]["a"], A2, rtol=1e-3)


def test_a_time_column_in_ms_says_so_and_is_read_as_s(tuy_csv: Path, tmp_path: Path, capsys):
    """A trace exported in ms ("t [ms]", or a units row under the header) read as s would
    be a drive a thousand times too slow; its unit is read, and said."""
    rows = [line.split(",") for line in tuy_csv.read_text().splitlines()[1:]]
    in_ms = [[f"{1e3 * float(r[0]):.9g}", *r[1:]] for r in rows]
    files = {
        "header": ("t [ms],u,y", in_ms, "ms"),
        "header, t found": ("t [ms],u (m/s),y (m/s)", in_ms, "ms"),
        "units row": ("t,u,y\nMS,m/s,m/s", in_ms, "ms"),
        "units row in s": ("t,u,y\n[s],[m/s],[m/s]", rows, "s"),
    }
    assert main(["identify", str(tuy_csv), "--json"]) == 0
    plain = json.loads(capsys.readouterr().out)
    assert plain["time_unit"] == "s"
    for name, (head, body, unit) in files.items():
        path = tmp_path / f"{name}.csv"
        path.write_text(head + "\n" + "\n".join(",".join(r) for r in body) + "\n")
        col = ["--time-col", "t [ms]"] if name == "header" else []
        assert main(["identify", str(path), *col, "--json"]) == 0, name
        doc = json.loads(capsys.readouterr().out)
        assert doc["time_unit"] == unit, name
        np.testing.assert_allclose(doc["a"], plain["a"], rtol=1e-6, err_msg=name)
        assert main(["identify", str(path), *col]) == 0
        said = f"{path} (time in ms, read as s): 6000 samples, dt 0.01 s"
        assert (said in capsys.readouterr().out) == (unit == "ms"), name
    path = tmp_path / "mm.csv"  # the command in mm/s, the response in m/s: K carries 1000
    path.write_text("t;u [mm/s];y [m/s]\n" + "\n".join(
        f"{r[0]};{1e3 * float(r[1]):.9g};{r[2]}" for r in rows))  # fmt: skip
    assert main(["identify", str(path), "--json"]) == 0
    out, err = capsys.readouterr()
    np.testing.assert_allclose(json.loads(out)["gain"], 1e-3 / A2[0], rtol=1e-6)
    assert err == (f"warning: {path}: the command is in mm/s and the response in m/s: the "
                   "gain K = 1/a_0 is in m/s per mm/s\n")  # fmt: skip
    path = tmp_path / "clock.csv"
    path.write_text("t,u,y\nhh:mm:ss,m/s,m/s\n" + "\n".join(",".join(r) for r in rows))
    assert main(["identify", str(path)]) == 2
    assert capsys.readouterr().err.startswith(
        f"error: {path}: column 't' is in 'hh:mm:ss', not a unit of time rig identify knows"
    )


def test_a_file_of_both_decimal_signs_is_refused(tmp_path: Path, capsys) -> None:
    """Where a comma is the decimal sign a point groups thousands: 1.234 is never guessed."""
    path = tmp_path / "mixed.csv"
    path.write_text("t;u;y\n0;0;0\n0,01;0,5;0,25\n0,02;1;1.234\n")
    assert main(["identify", str(path)]) == 2
    assert capsys.readouterr().err == (
        f"error: {path} line 4, column 'y': '1.234' has a decimal point where line 3 has a "
        "decimal comma; write the file with one of them\n"
    )


def test_a_header_separated_by_spaces_says_so(tmp_path: Path, capsys) -> None:
    path = tmp_path / "spaces.csv"
    hint = "the header is one column: separate its names with commas, semicolons or tabs"
    path.write_text("t u y\n0 0 0\n")
    assert main(["identify", str(path)]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {path} line 2, column 't u y': '0 0 0' is not a number; {hint}\n"
    path.write_text("t u y\n")  # no rows to read: the columns asked for are missing
    assert main(["identify", str(path)]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {path} has no column 'y' (columns: t u y); {hint}\n"


def test_duplicate_column_names_are_an_error(tmp_path: Path, capsys) -> None:
    path = tmp_path / "dup.csv"
    path.write_text("t,u,u\n0,0,0\n")
    assert main(["identify", str(path)]) == 2
    assert (
        capsys.readouterr().err == f"error: {path}: the header names column 'u' twice; rename one\n"
    )


@pytest.mark.parametrize("suffix", [".csv", ".blf"])
def test_devices_and_fifos_are_refused(tmp_path: Path, capsys, suffix: str) -> None:
    fifo = tmp_path / f"pipe{suffix}"
    os.mkfifo(fifo)
    for path in (fifo, Path("/dev/zero")):
        assert main(["identify", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and "not a regular file" in err and err.count("\n") == 1


def test_reading_a_csv_takes_memory_of_the_order_of_its_size(tmp_path: Path) -> None:
    import tracemalloc

    from rig.core.recorder import RunRecord
    from rig.io.recordfile import CsvLayout, read_csv_record, write_run_record

    t = np.arange(0.0, 2000.0, 0.01)
    u = ramp(t, 0.5, 1.0, start_s=0.5)
    path = tmp_path / "big.csv"  # as the rig writes records: t to the us, 10 digits
    write_run_record(path, RunRecord(t, u, control_response(A2, t, u)), {})
    size = path.stat().st_size
    tracemalloc.start()
    record = read_csv_record(path, CsvLayout()).record
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert len(record) == t.size
    # The columns as floats (about the text's size), the record's own read-only copies and
    # its checks' temporaries: about 4x. Cells kept as strings took some 25x.
    assert peak < 5 * size, f"peak {peak / 1e6:.1f} MB for a {size / 1e6:.1f} MB file"


def test_json_output_is_strict_json() -> None:
    from rig.io.storage import to_json

    text = to_json({"a": float("nan"), "b": [float("inf"), 1.5], "c": np.float64("-inf")})
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": None}


def test_the_cli_json_never_holds_nan_or_infinity(tuy_csv: Path, capsys) -> None:
    assert main(["identify", str(tuy_csv), "--json"]) == 0

    def refuse(token: str) -> None:
        raise ValueError(f"not JSON: {token}")

    json.loads(capsys.readouterr().out, parse_constant=refuse)


@pytest.mark.parametrize(
    ("dt", "scale", "message"),
    [(1e-300, 1.0, "below 1e-09 s"), (0.01, 1e-300, "below 1e-100"), (0.01, 1e200, "beyond")],
)
def test_absurd_scales_are_typed_errors_without_noise(dt, scale, message, capfd) -> None:
    import ident

    t = np.arange(2000) * dt
    u = scale * ramp(t, 100 * dt, 1.0)
    y = scale * control_response(A2, np.arange(2000) * 0.01, ramp(np.arange(2000) * 0.01, 1, 1))
    with pytest.raises(ident.errors.RecordError, match=message):
        ident.identify(ident.Record(t, u, y))
    out, err = capfd.readouterr()
    assert out == err == ""  # no LAPACK or numpy chatter on the file descriptors


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=lambda s: s.name)
def test_a_signal_during_start_up_is_one_line(tmp_path: Path, sig: signal.Signals) -> None:
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys; from rig.cli import main; sys.exit(main())",
         "campaign", "--out", str(tmp_path), "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    time.sleep(0.6)  # importing numpy, scipy, rerun
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, err
    assert "Traceback" not in err
    assert err.startswith("error: stopped by") and err.count("\n") == 1, err


@pytest.mark.parametrize("then", ["goes on", "breaks"])
def test_a_signal_swallowed_at_start_up_is_the_stop(
    tmp_path: Path, capsys, monkeypatch, then: str
) -> None:
    """A Ctrl-C whose ``Interrupted`` an import swallowed (found by hand: pandas left half
    made, a later AttributeError an "internal error"): the CLI stops with the one line of a
    start-up stop, before any bus or folder, whether start-up goes on or breaks."""
    import rig.app.campaign
    from rig.io import signals

    load = rig.app.campaign.DriveLink.load

    def interrupted_import(bench):
        with contextlib.suppress(signals.Interrupted):
            signals._handler(signal.SIGINT, sys._getframe())
        if then == "breaks":
            raise AttributeError("partially initialized module 'pandas' has no attribute 'x'")
        return load(bench)

    monkeypatch.setattr(rig.app.campaign.DriveLink, "load", interrupted_import)
    out = tmp_path / "out"
    assert main(["campaign", "--out", str(out), "--no-history"]) == 130
    assert capsys.readouterr().err == "error: stopped by SIGINT; nothing was running on the bus\n"
    assert not out.exists()


def test_a_stop_says_whether_it_stopped_a_run(tmp_path: Path) -> None:
    """Only a stop that ended a run brought a drive to rest; one before the first run, or
    between runs, found nothing moving and says so."""
    from types import SimpleNamespace

    from rig.app.campaign import CampaignResult
    from rig.cli.campaign import _stopped

    def result(*stopped: int | None) -> CampaignResult:
        runs = [SimpleNamespace(line_speed_m_min=v, stopped_by=s)
                for v, s in zip((6.0, 15.0), stopped, strict=False)]  # fmt: skip
        return CampaignResult(tmp_path, runs, [])  # type: ignore[arg-type]

    assert _stopped(result(), 2) == "stopped by SIGINT before the first run; nothing was commanded"
    assert (
        _stopped(result(None, 15), 15) == "stopped by SIGTERM; the drive was brought to rest first"
    )
    assert _stopped(result(None), 1) == (
        "stopped by SIGHUP after the 6 m/min run; no further run was started"
    )


def test_a_plant_the_simulator_cannot_integrate_is_refused(tmp_path: Path, capsys) -> None:
    plant = tmp_path / "light.toml"
    plant.write_text(
        (Path(__file__).parents[1] / "configs" / "plant" / "flying_saw.toml").read_text()
        .replace("mass_kg = 5000.0", "mass_kg = 0.1")
    )  # fmt: skip
    assert "mass_kg = 0.1" in plant.read_text()
    out = tmp_path / "out"
    assert main(["run", "--line-speed", "30", "--plant", str(plant), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {plant}: integration.step_s") and "load.mass_kg" in err
    assert not out.exists()


def test_a_diverging_simulation_is_a_typed_error() -> None:
    from plant_sim import Plant
    from plant_sim.hydraulic import PlantDivergedError

    plant = Plant.from_toml(Path(__file__).parents[1] / "configs" / "plant" / "flying_saw.toml")
    plant.state[6] = float("inf")
    with pytest.raises(PlantDivergedError, match="not finite"):
        plant.advance(0.0, 0.0, 0.005)


def test_a_signal_swallowed_during_start_up_still_stops_the_campaign(tmp_path: Path) -> None:
    """Library code that catches everything (a parser's bare except) can swallow the
    ``Interrupted`` a start-up signal raises: the request must still hold, and stops the
    campaign as its guarded block begins, before a bus is opened or a folder made."""
    from conftest import bench

    from rig.app.campaign import run_campaign
    from rig.io import signals

    with signals.installed():
        with contextlib.suppress(KeyboardInterrupt):  # as the library code did
            signal.raise_signal(signal.SIGTERM)
        with pytest.raises(signals.Interrupted) as stop:
            run_campaign(bench(line_speeds_m_min=(30.0,)), tmp_path, progress=None)
    assert stop.value.signum == signal.SIGTERM
    assert list(tmp_path.iterdir()) == []


def test_mf4_without_asammdf_is_refused_before_anything(tmp_path: Path, capsys) -> None:
    from unittest import mock

    config = tmp_path / "bench.toml"
    config.write_text('[bus]\ninterface = "virtual"\n[campaign]\nframes_suffix = ".mf4"\n')
    real = importlib.util.find_spec
    gone = lambda name, *a: None if name == "asammdf" else real(name, *a)  # noqa: E731
    with mock.patch("importlib.util.find_spec", gone):
        assert main(["campaign", str(config), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "needs asammdf" in err and "ramprig[mf4]" in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


# -- the CLI as the can-utils / python-can user expects it ---------------------------------

RIG = [sys.executable, "-c", "import sys; from rig.cli import main; sys.exit(main())"]


def _rig(*args: str, env: dict | None = None, cwd: Path | None = None):
    import subprocess

    return subprocess.run([*RIG, *args], capture_output=True, text=True, timeout=300,
                          env={**os.environ, **(env or {})}, cwd=cwd)  # fmt: skip


def test_version_and_debug_on_either_side(tmp_path: Path, capsys) -> None:
    from importlib.metadata import version

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"rig {version('ramprig')}"
    for argv in (["--debug", "identify", "x.json"], ["identify", "x.json", "--debug"]):
        with pytest.raises(RigError):  # --debug: the exception itself, not one line
            main(argv)


def test_help_imports_nothing_heavy_and_has_no_markup() -> None:
    import subprocess

    probe = (
        "import sys; from rig.cli import build_parser; build_parser(); "
        "print(sorted(m for m in ('numpy', 'scipy', 'control', 'rerun', 'matplotlib', "
        "'cantools') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True).stdout  # fmt: skip
    assert out.strip() == "[]"
    from rig.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, command in sub.choices.items():
        text = command.format_help()
        assert "``" not in text and ":func:" not in text, name
        for action in command._actions:
            assert action.help, f"rig {name} {action.option_strings or action.dest}: no help"


def test_a_virtual_bus_from_the_environment_starts_the_drive(tmp_path: Path) -> None:
    config = tmp_path / "bench.toml"
    config.write_text(
        f'[plant]\npath = "{DEFAULT_PLANT}"\n[campaign]\nline_speeds_m_min = [30.0]\n'
    )
    done = _rig("campaign", str(config), "--out", str(tmp_path / "out"), "--quiet",
                env={"CAN_INTERFACE": "virtual", "CAN_CHANNEL": "from_env"})  # fmt: skip
    assert done.returncode == 0, done.stderr
    flags = _rig("run", str(config), "--line-speed", "30", "-i", "virtual", "-c", "flag",
                 "--node-id", "3", "--out", str(tmp_path / "out2"), "--quiet")  # fmt: skip
    assert flags.returncode == 0, flags.stderr
    (result,) = (tmp_path / "out2").glob("*/01_30mpm/result.json")
    doc = json.loads(result.read_text())
    assert doc["config"]["bus"]["channel"] == "flag" and doc["config"]["campaign"]["node_id"] == 3


@pytest.mark.parametrize(
    ("argv", "said"),
    [
        (["sim", "-i", "kvaser"], "interface kvaser needs a channel: pass -c/--channel"),
        (["sim", "-i", "virtual", "--drop", "1.5"], "--drop 1.5: outside the allowed range"),
        (["run", "--line-speed", "30", "--node-id", "300"], "--node-id 300: a CANopen node id"),
        (["run", "--line-speed", "30", "--out", ""], "argument --out: empty"),
        (["identify", "result.json"], "reads a CSV record (.csv, .txt), a run folder or a CAN"),
    ],
)
def test_errors_name_what_the_user_typed(argv, said, tmp_path: Path, capsys) -> None:
    (tmp_path / "result.json").write_text("{}")
    with contextlib.chdir(tmp_path):
        assert main(argv) == 2
    err = capsys.readouterr().err
    assert said in err and err.count("\n") == 1, err


def test_config_and_os_errors_read_as_sentences(tmp_path: Path, capsys) -> None:
    utf = tmp_path / "latin1.toml"
    utf.write_bytes(b'[bus]\ninterface = "virtual"\n# caf\xe9\n')
    assert main(["campaign", str(utf), "--out", str(tmp_path)]) == 2
    assert (
        capsys.readouterr().err
        == f"error: {utf}: not valid TOML: not UTF-8 text (byte 0xe9 at offset 33)\n"
    )
    afile = tmp_path / "afile"
    afile.write_text("")
    assert main(["run", "--line-speed", "30", "--out", str(afile)]) == 2
    assert f"{afile}: exists and is not a folder" in capsys.readouterr().err
    options = tmp_path / "options.toml"
    options.write_text(f'[bus]\ninterface = "virtual"\n[bus.options]\nreceive_own_mesages = true\n'
                       f'[plant]\npath = "{DEFAULT_PLANT}"\n')  # fmt: skip
    assert main(["run", str(options), "--line-speed", "30", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "bus.options.receive_own_mesages: not an option of python-can's virtual bus" in err
    assert "receive_own_messages" in err and not (tmp_path / "o").exists()


def _pty_run(*args: str, env: dict | None = None) -> str:
    """The CLI on a pseudo-terminal, as a person sees it."""
    import pty
    import subprocess

    leader, follower = pty.openpty()
    proc = subprocess.Popen([*RIG, *args], stdout=follower, stderr=follower, close_fds=True,
                            env={**os.environ, "COLUMNS": "120", **(env or {})})  # fmt: skip
    os.close(follower)
    chunks = []
    while True:
        try:
            data = os.read(leader, 65536)
        except OSError:
            break
        if not data:
            break
        chunks.append(data)
    proc.wait(timeout=300)
    os.close(leader)
    return b"".join(chunks).decode(errors="replace")


def test_colour_on_a_terminal_only_and_never_with_no_color(tmp_path: Path) -> None:
    argv = ("run", "--line-speed", "30", "--out", str(tmp_path))
    tty = _pty_run(*argv)
    assert "\x1b[32m" in tty or "\x1b[1;32m" in tty  # "ok" in green
    assert "campaign" in tty and "━" in tty  # the progress bars
    plain = _pty_run(*argv, env={"NO_COLOR": "1"})
    assert not re.search(r"\x1b\[[0-9;]*3[0-7]m", plain)  # bold is fine, no colour
    piped = _rig(*argv)
    assert "\x1b" not in piped.stdout + piped.stderr
    rows = [line for line in piped.stdout.splitlines() if line.strip().startswith("30 ")]
    # Aligned columns: every field of the row stands apart from its neighbours.
    assert len(re.split(r"\s{2,}", rows[0].strip())) == 11, rows


@pytest.mark.parametrize(
    ("argv", "drive", "expected"),
    [
        ([], "", "after_cycle"),
        (["--protocol", "canopen"], "", "at_sync"),  # CiA 301's synchronous TPDO
        (["--protocol", "canopen", "--feedback-sampled", "after_cycle"], "", "after_cycle"),
        (["--bench", "{bench}"], 'protocol = "canopen"', "at_sync"),
        (
            ["--bench", "{bench}"],
            'protocol = "canopen"\nfeedback_sampled = "after_cycle"',
            "after_cycle",
        ),
        (
            ["--bench", "{bench}", "--feedback-sampled", "at_sync"],
            'feedback_sampled = "after_cycle"',
            "at_sync",
        ),
    ],
)
def test_the_simulator_samples_as_told_else_as_the_rig_reads_it(
    argv: list[str], drive: str, expected: str, tmp_path: Path
) -> None:
    """The standalone drive (on vcan0, on a bench's adapter) samples its answers as the
    rig's [drive] reads them, unless its own option says otherwise."""
    from plant_sim.cli import add_arguments, build_node

    toml = tmp_path / "bench.toml"
    toml.write_text(f"[drive]\n{drive}\n")
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args([a.format(bench=toml) for a in argv])
    assert build_node(args).feedback_sampled == expected


@pytest.mark.parametrize("flag", ["--reversed-command", "--reversed-feedback", "--dead-feedback"])
def test_the_simulators_wiring_faults_reach_its_drive(flag: str) -> None:
    """The standalone drive takes the wiring faults the fault matrix runs: its set-point
    applied the other way round, its velocity reported with the wrong sign, or as 0."""
    from plant_sim.cli import add_arguments, build_node

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    node = build_node(parser.parse_args([flag]))
    faults = node.plant.config.faults
    assert (faults.reversed_command, faults.reversed_feedback, faults.dead_feedback) == (
        flag == "--reversed-command",
        flag == "--reversed-feedback",
        flag == "--dead-feedback",
    )


def test_a_campaigns_plan_is_what_it_will_command_and_sends_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``rig campaign --plan``: a row per line speed from the config alone (configs/
    bench.toml: ramps of 0.35 s, held 1 s at least and 60 s at most, ramp-down at 2 m/s^2,
    the simulated drive's 4.7 m ahead less 0.2 m of margin); no bus, no folder."""
    from rig.app.config import load_bench

    cfg = load_bench().campaign
    out = tmp_path / "out"
    assert main(["campaign", "--plan", "--out", str(out)]) == 0
    assert not out.exists()
    text = capsys.readouterr().out
    rows = [ln.split() for ln in text.splitlines() if re.match(r"^\s*\d", ln)]
    assert [float(r[0]) for r in rows] == list(cfg.line_speeds_m_min)
    travel = 4.7 - 0.2
    for r, v_line in zip(rows, cfg.line_speeds_m_min, strict=True):
        v = v_line / 60
        stop = v * v / (2 * cfg.deceleration_m_s2)
        hold = min(cfg.max_record_s, (travel - v * 0.35 / 2 - stop) / v)
        least = v * (0.35 / 2 + cfg.min_record_s) + stop
        most = v * (0.35 / 2 + hold) + stop
        expected = [v, 0.35, v / 0.35, cfg.min_record_s, hold, least, most, stop]
        got = [float(x) for x in (r[1], r[2], r[3], r[4], r[6], r[7], r[9], r[10])]
        np.testing.assert_allclose(got, expected, rtol=5e-3)
    assert "travel budget: 4.5 m ahead of each run's start, 0.1 m behind it" in text
    # What the campaign refuses, the plan refuses: one line, exit 2.
    assert main(["campaign", "--plan", "--line-speeds", "120", "--out", str(out)]) == 2
    assert "exceeds the limit max_setpoint_m_s" in capsys.readouterr().err
    assert main(["campaign", "--plan", "--resume", str(tmp_path)]) == 2
    assert "drop --plan" in capsys.readouterr().err


def test_the_config_is_taken_first_or_as_config_option(tmp_path: Path, capsys) -> None:
    """``rig identify`` and ``rig history`` take ``--config``; so do ``rig campaign`` and
    ``rig run``, beside the positional; two different ones are refused, not guessed."""
    config = tmp_path / "bench.toml"
    text = (Path(__file__).parents[1] / "configs" / "bench.toml").read_text()
    config.write_text(text.replace("line_speeds_m_min = [6.0, 15.0, 30.0, 60.0, 90.0]",
                                   "line_speeds_m_min = [12.0, 24.0]"))  # fmt: skip
    config.with_name("plant").symlink_to(Path(__file__).parents[1] / "configs" / "plant")
    plans = []
    for argv in (["campaign", str(config)], ["campaign", "--config", str(config)],
                 ["campaign", str(config), "--config", str(config)]):  # fmt: skip
        assert main([*argv, "--plan"]) == 0
        out = capsys.readouterr().out
        plans.append([ln.split()[0] for ln in out.splitlines() if re.match(r"^\s*\d", ln)])
    assert plans == [["12", "24"]] * 3
    assert main(["run", "--config", str(config), "--line-speed", "12", "--plan"]) == 0
    assert main(["campaign", "a.toml", "--config", str(config), "--plan"]) == 2
    err = capsys.readouterr().err
    assert err.endswith(f"error: two configs given, a.toml and --config {config}: give one\n")


COMMANDS_AS_GIVEN = [["campaign"], ["run", "--line-speed", "12"], ["identify", "x.csv"],
                     ["history"], ["report", "folder"], ["view", "folder"], ["sim"]]  # fmt: skip


@pytest.mark.parametrize("argv", COMMANDS_AS_GIVEN)
def test_an_unknown_option_points_at_its_subcommands_help(argv: list[str], capsys) -> None:
    command = argv[0]
    assert main([*argv, "--no-such-option"]) == 2
    assert capsys.readouterr().err == (
        f"error: unrecognized arguments: --no-such-option (see rig {command} --help)\n"
    )


def test_the_simulators_enable_speed_gain_and_feedback_faults_come_from_its_options() -> None:
    from plant_sim.cli import add_arguments, build_node

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    node = build_node(parser.parse_args(["--enable-lost-at", "1.5", "--setpoint-limit", "0.4",
                                         "--frozen-feedback-at", "2.5", "--pump-lost-at", "0.9",
                                         "--setpoint-gain", "3"]))  # fmt: skip
    assert node.plant.config.faults.enable_lost_at_s == 1.5
    assert node.plant.config.faults.frozen_feedback_at_s == 2.5
    assert node.plant.config.faults.pump_lost_at_s == 0.9
    assert node.plant.config.faults.setpoint_gain == 3.0
    assert node.plant.config.faults.setpoint_limit_m_s == 0.4
