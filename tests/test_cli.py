"""``rig identify``: output, JSON, and one-line errors with exit code 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import control_response, ramp

from rig.cli import main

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
    assert "\n* 2 " in out  # the chosen order is marked in the ladder


def test_json_output(tuy_csv: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["identify", str(tuy_csv), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for key in ("order", "a", "gain", "wn", "zeta", "t_eq_s", "fit_percent", "ramp_time_s"):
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
    assert done.stderr.strip() == (
        "error: options: faults.drop_probability: -1.0 is outside the allowed range [0, 1]"
    )


def test_an_unexpected_exception_is_still_one_line(monkeypatch, capsys) -> None:
    import rig.cli.identify as identify_cmd

    def broken(args):
        raise KeyError("boom")

    monkeypatch.setattr(identify_cmd, "run", broken)  # main builds its parser afresh
    assert main(["identify", "x.csv"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: internal error KeyError") and err.count("\n") == 1
