"""The paper's Table 1: the real flying-saw recording, only the response tabulated.

The paper gives neither the sample interval nor the ramp time. Assumed here: samples every
DT_S = 0.02 s with sample 1 at t = 0.02 s, and a ramp of TAU_S = 0.35 s from t = 0. These
round values lie next to the least-squares fit of the paper's own identified model (eq. 38)
to the table (dt 0.0172 s, tau 0.326 s). The tacho gives 6 V per m/s; the command's final
value is taken as 1.5 m/s (90 m/min line speed).
"""

from __future__ import annotations

import numpy as np
import pytest

import ident
from ident.errors import NotSettledError


# The paper's method and order rule are what these tests are about.
def identify_moments(record: ident.Record, **settings) -> ident.IdentResult:
    return ident.identify(record, ident.Settings(method="moments", **settings))


DT_S, TAU_S, X_FINAL = 0.02, 0.35, 1.5
VOLT_PER_M_S = 6.0


def table1_record(volts: np.ndarray) -> ident.Record:
    t = DT_S * np.arange(1, volts.size + 1)
    return ident.Record.with_ramp_input(t, volts / VOLT_PER_M_S, TAU_S, X_FINAL)


def test_second_order_with_fit_above_95_percent(table1_volts: np.ndarray) -> None:
    # The recording ends 0.5 s after the ramp: the paper's own record is short (its cut-off
    # tail changes the moment coefficients by 6%), so the truncation condition is relaxed
    # to 10% here (see the next test for the default).
    result = identify_moments(table1_record(table1_volts), tail_tolerance=0.1)
    assert result.order == 2
    assert result.fit.fit_percent >= 95.0
    assert result.facts.y_final == pytest.approx(8.86 / VOLT_PER_M_S, rel=0.01)
    # Near the paper's eq. (40) (wn 10.847 rad/s, zeta 0.6928), given the assumed dt and tau.
    assert result.model.wn_rad_s == pytest.approx(10.847, rel=0.1)
    assert result.model.zeta == pytest.approx(0.6928, abs=0.2)


def test_default_tolerance_asks_for_a_longer_record(table1_volts: np.ndarray) -> None:
    record = table1_record(table1_volts)
    with pytest.raises(NotSettledError, match="record at least") as info:
        identify_moments(record)
    assert info.value.required_s is not None
    assert info.value.required_s > record.t_s[-1]
