"""The paper's Tables 2 and 3: generated responses identified back to their coefficients."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import control_response, ramp, read_table

import ident

TABLE2 = read_table("paper_table2_systems.csv")
TABLE3 = read_table("paper_table3_identified.csv")
DT_S = 0.01
RECORD_S = 80.0  # the slowest row (a0 = 0.2) settles to 1e-7 well within this


@pytest.mark.parametrize("row", TABLE2, ids=lambda r: f"tau{r['ramp_time_s']}-a0{r['a0']}")
def test_table2_rows_identified_within_0p1_percent(row: dict[str, float]) -> None:
    a_true = (row["a0"], row["a1"], row["a2"])
    tau = row["ramp_time_s"]
    t = np.arange(0.0, RECORD_S + DT_S / 2, DT_S)
    y = control_response(a_true, t, ramp(t, tau, 1.0))
    result = ident.identify(ident.Record.with_ramp_input(t, y, tau, 1.0))
    assert result.order == 2
    np.testing.assert_allclose(result.model.a, a_true, rtol=1e-3)
    # No worse than the paper's own program (Table 3, printed to 3 decimals) on any coefficient.
    paper = TABLE3[TABLE2.index(row)]
    for k, name in enumerate(("a0", "a1", "a2")):
        assert abs(result.model.a[k] - a_true[k]) <= abs(paper[name] - a_true[k]) + 5e-4


@pytest.mark.parametrize("row", TABLE2, ids=lambda r: f"tau{r['ramp_time_s']}-a0{r['a0']}")
def test_measured_ramp_input_gives_the_same_as_the_analytic_one(row: dict[str, float]) -> None:
    """The input column read as data: ramp start, tau and x(inf) found from the samples."""
    a_true = (row["a0"], row["a1"], row["a2"])
    tau = row["ramp_time_s"]
    t = np.arange(0.0, RECORD_S + DT_S / 2, DT_S)
    u = ramp(t, tau, 2.5, start_s=1.0)
    result = ident.identify(ident.Record(t, u, control_response(a_true, t, u)))
    assert result.facts.input_kind is ident.InputKind.RAMP
    assert result.facts.ramp_time_s == pytest.approx(tau, rel=1e-9)
    assert result.facts.ramp_start_s == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(result.model.a, a_true, rtol=1e-3)
