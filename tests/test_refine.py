"""The refined method: at the Cramer-Rao bound, honest about its uncertainty, and robust."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import control_response, ramp

import ident
from ident.errors import NotSettledError
from rig.cli import main

A2 = (1.0, 0.6, 0.08)  # wn 3.54 rad/s, zeta 1.06
DT = 0.01


def noisy_records(a, n_records: int, noise: float, seed: int, duration: float = 12.0):
    t = np.arange(0.0, duration, DT)
    u = ramp(t, 0.5, 1.0, start_s=1.0)
    y0 = control_response(a, t, u)
    rng = np.random.default_rng(seed)
    sigma = noise * y0[-1]
    return t, u, y0, sigma, [y0 + sigma * rng.standard_normal(t.size) for _ in range(n_records)]


def test_refined_reaches_the_crlb_and_moments_do_not() -> None:
    """60 seeded noisy records at 1% noise: the refined RMSE of every coefficient is within
    30% of the bound (the spread of an RMSE from 60 draws is about 10%), the moments' a_1
    and a_2 far above it; the reported standard errors match the bound."""
    t, u, _, sigma, records = noisy_records(A2, 60, 0.01, seed=7)
    bound = np.sqrt(np.diag(ident.crlb(ident.AllPoleModel(A2), t, u, sigma)))[:3]
    refined, moments, reported = [], [], []
    moment_failures = 0
    for y in records:
        r = ident.identify(ident.Record(t, u, y), ident.Settings(order=2))
        refined.append(r.model.a)
        reported.append(r.uncertainty.a_std)
        try:
            m = ident.identify(ident.Record(t, u, y), ident.Settings(order=2, method="moments"))
        except ident.IdentError:  # noise made the order-2 moment model unstable
            moment_failures += 1
            continue
        moments.append(m.model.a)
    rmse_refined = np.sqrt(np.mean((np.array(refined) - A2) ** 2, axis=0))
    rmse_moments = np.sqrt(np.mean((np.array(moments) - A2) ** 2, axis=0))
    assert np.all(rmse_refined / bound < 1.3)
    # a_0 = x(inf)/y(inf) is nearly as good either way; the t^k-weighted tail costs a_1, a_2.
    ratio = rmse_moments / bound
    assert ratio[0] > 1.1 and np.all(ratio[1:] > 3.0) and moment_failures < 10
    np.testing.assert_allclose(np.mean(reported, axis=0), bound, rtol=0.1)


def test_95_percent_intervals_cover_the_truth() -> None:
    t, u, _, _, records = noisy_records(A2, 60, 0.01, seed=11)
    hits = 0
    for y in records:
        r = ident.identify(ident.Record(t, u, y), ident.Settings(order=2))
        hits += abs(r.model.wn_rad_s - np.sqrt(A2[0] / A2[2])) <= 1.96 * r.uncertainty.wn_std_rad_s
    assert 50 <= hits <= 60  # 95% of 60 is 57; a binomial spread of about 2


def test_order_is_picked_by_bic_under_noise() -> None:
    t, u, _, _, records = noisy_records((1.0, 2.5, 2.0, 0.5), 20, 0.01, seed=3, duration=25.0)
    orders = [ident.identify(ident.Record(t, u, y)).model.order for y in records]
    assert orders.count(3) >= 19


def test_dead_time_is_found_and_reported() -> None:
    t = np.arange(0.0, 12.0, DT)
    u = ramp(t, 0.5, 1.0, start_s=1.0)
    y = np.interp(t - 0.08, t, control_response(A2, t, u), left=0.0)  # 80 ms dead time
    y = y + 0.002 * np.random.default_rng(5).standard_normal(t.size)
    r = ident.identify(ident.Record(t, u, y), ident.Settings(order=2))
    assert r.delay_s == pytest.approx(0.08, abs=3 * r.uncertainty.delay_std_s + 0.002)
    np.testing.assert_allclose(r.model.a, A2, rtol=0.03)
    assert r.t_eq_s == pytest.approx(A2[1] / A2[0] + 0.08, rel=0.02)
    assert ident.identify(ident.Record(t, u, control_response(A2, t, u))).delay_s == 0.0


def _delay_fits(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    """The dead times of every delay fit the ladder runs, as they are run."""
    from ident import ladder

    fitted: list[float] = []
    refine = ladder.ref.refine

    def counted(*args, **kwargs):
        r = refine(*args, **kwargs)
        if kwargs.get("delay"):
            fitted.append(r.delay_s)
        return r

    monkeypatch.setattr(ladder.ref, "refine", counted)
    return fitted


def test_the_delay_fit_runs_only_where_the_score_test_sees_a_dead_time(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Without a dead time the cost falls as Td grows on about half of all records (the
    noise's sign); the score test's prediction rules most of those out, and where it lets a
    fit run that fit keeps no delay. With one, every record is fitted and the delay found."""
    fitted = _delay_fits(monkeypatch)
    t, u, y0, sigma, records = noisy_records(A2, 40, 0.01, seed=21)
    delays = [ident.identify(ident.Record(t, u, y), ident.Settings(order=2)).delay_s
              for y in records]  # fmt: skip
    assert len(fitted) <= 6, len(fitted)  # the sign alone: some 20 of 40
    assert not any(delays)
    fitted.clear()
    y_late = np.interp(t - 0.08, t, y0, left=0.0)
    rng = np.random.default_rng(22)
    for _ in range(5):
        y = y_late + sigma * rng.standard_normal(t.size)
        r = ident.identify(ident.Record(t, u, y), ident.Settings(order=2))
        assert r.delay_s == pytest.approx(0.08, abs=3 * r.uncertainty.delay_std_s + 0.002)
    assert len(fitted) == 5


def test_a_delay_fit_that_fails_leaves_the_refined_fit(monkeypatch: pytest.MonkeyPatch) -> None:
    """A dead-time fit that overflows is one candidate less, not a failed refinement."""
    from ident import ladder

    refine = ladder.ref.refine

    def overflowing(*args, **kwargs):
        if kwargs.get("delay"):
            raise FloatingPointError("overflow encountered in multiply")
        return refine(*args, **kwargs)

    monkeypatch.setattr(ladder.ref, "refine", overflowing)
    t = np.arange(0.0, 12.0, DT)
    u = ramp(t, 0.5, 1.0, start_s=1.0)
    y = np.interp(t - 0.08, t, control_response(A2, t, u), left=0.0)
    y = y + 0.002 * np.random.default_rng(5).standard_normal(t.size)
    r = ident.identify(ident.Record(t, u, y), ident.Settings(order=2))
    assert r.delay_s == 0.0 and r.ladder[1].refined_a is not None
    assert any("dead-time fit failed" in w for w in r.warnings)
    assert not any("refinement failed" in w for w in r.warnings)


def test_offset_and_initial_velocity() -> None:
    """A drive already moving at 0.3 before the ramp, with a sensor offset: both are offsets."""
    t = np.arange(0.0, 12.0, DT)
    u_dev = ramp(t, 0.5, 1.0, start_s=1.0)
    y = control_response(A2, t, u_dev) + 0.3 / A2[0] + 0.05
    r = ident.identify(ident.Record(t, u_dev + 0.3, y), ident.Settings(order=2))
    np.testing.assert_allclose(r.model.a, A2, rtol=1e-6)
    assert r.facts.y_offset == pytest.approx(0.35, abs=1e-9)


def test_slow_drift_is_measured_before_the_ramp_and_removed() -> None:
    t = np.arange(0.0, 14.0, DT)
    u = ramp(t, 0.5, 1.0, start_s=3.0)
    drift = 0.01 * t  # 1% of y(inf) per second
    y = control_response(A2, t, u) + drift
    y = y + 0.001 * np.random.default_rng(2).standard_normal(t.size)
    r = ident.identify(ident.Record(t, u, y), ident.Settings(order=2))
    assert any("drifts by 0.0099" in w for w in r.warnings)
    np.testing.assert_allclose(r.model.a, A2, rtol=0.02)


def test_outliers_are_replaced() -> None:
    t, u, _, _, (y,) = noisy_records(A2, 1, 0.005, seed=4)
    spiky = y.copy()
    spiky[[150, 400, 655, 900]] += [0.5, -0.4, 0.6, 0.3]  # glitches of 60-120 sigma
    clean = ident.identify(ident.Record(t, u, y), ident.Settings(order=2))
    r = ident.identify(ident.Record(t, u, spiky), ident.Settings(order=2))
    assert any("4 outlier sample(s)" in w for w in r.warnings)
    np.testing.assert_allclose(r.model.a, clean.model.a, rtol=0.01)


def test_a_tail_not_quite_settled_is_extrapolated_with_a_warning() -> None:
    a = (0.5, 1.5, 1.0)  # slow pole at -0.5
    t = np.arange(0.0, 14.0, DT)
    u = ramp(t, 0.5, 1.0, start_s=1.0)
    y = control_response(a, t, u)
    with pytest.raises(NotSettledError):
        ident.identify(ident.Record(t, u, y), ident.Settings(method="moments"))
    r = ident.identify(ident.Record(t, u, y), ident.Settings(order=2))
    assert any("extrapolates" in w for w in r.warnings)
    np.testing.assert_allclose(r.model.a, a, rtol=1e-4)


def _fast_system_step_record(draw: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """W = 1/(s^2 + 11 s + 30) (the paper's Table 2), a step held from the first sample,
    60 s at 10 ms, 1% noise: the long settled tail makes the moments' a_2 noisy."""
    t = np.arange(0.0, 60.0, 0.01)
    u = np.ones_like(t)
    y0 = control_response((30.0, 11.0, 1.0), t, u)
    rng = np.random.default_rng(70210)
    for _ in range(draw):
        rng.standard_normal(t.size)
    return t, u, y0 + 0.01 * y0[-1] * rng.standard_normal(t.size)


@pytest.mark.parametrize("order", [2, None])
def test_a_bad_moment_start_does_not_trap_the_refinement(order: int | None) -> None:
    """On this record the moments give a_2 = 35 (truth 1): started there, Gauss-Newton
    settled with a_2 -> 0 at a fit worse than the first-order model's, which order 2 nests.
    The nested start from the order below finds the minimum: near the truth, and no worse
    than order 1."""
    t, u, y = _fast_system_step_record(288)
    rec = ident.Record(t, u, y, intersample="zoh")
    assert ident.identify(rec, ident.Settings(method="moments", order=2)).model.a[2] > 10
    result = ident.identify(rec, ident.Settings(order=order))
    assert result.model.order == 2
    np.testing.assert_allclose(result.model.a, (30.0, 11.0, 1.0), rtol=0.1)
    first = ident.identify(rec, ident.Settings(order=1))
    assert result.fit.rmse <= first.fit.rmse


def test_a_fixed_order_fit_that_looks_trapped_is_not_fitted_again(monkeypatch) -> None:
    """The fixed order's fit from its moment start is far from the noise here, so the ladder
    from order 1 runs: it reuses that fit for its own rung instead of repeating it (the
    same start, the same numbers), and still finds the nested start's minimum."""
    from ident import refine

    t, u, y = _fast_system_step_record(288)
    rec = ident.Record(t, u, y, intersample="zoh")
    moment_start = ident.identify(rec, ident.Settings(method="moments", order=2)).model.a
    starts: list[tuple[float, ...]] = []
    real = refine.refine

    def spy(start, *args, **kwargs):
        starts.append(tuple(start))
        return real(start, *args, **kwargs)

    monkeypatch.setattr(refine, "refine", spy)
    result = ident.identify(rec, ident.Settings(order=2))
    from_moments = [s for s in starts if len(s) == 3 and np.allclose(s, moment_start, rtol=1e-12)]
    assert len(from_moments) == 1
    assert any(len(s) == 2 for s in starts)  # the ladder ran from order 1
    np.testing.assert_allclose(result.model.a, (30.0, 11.0, 1.0), rtol=0.1)


def test_a_noise_free_record_is_refined_up_to_the_order_that_fits_it(monkeypatch) -> None:
    """The paper's design pair, noise-free (python-control): order 2 fits it to round-off,
    so order 3 could only tie, and BIC would take order 2 anyway. The refinement stops
    there; the order-3 rung keeps its moment fit alone (its moments put a_3 at round-off, a
    pole at 1e10 rad/s, from which Gauss-Newton halved its way through 30 simulations)."""
    from ident import refine

    wn, zeta = 12.55, 0.7
    truth = (1.0, 2 * zeta / wn, 1 / wn**2)
    t = np.arange(10_001) * 1e-3
    u = ramp(t, 0.35, 1.0)
    orders: list[int] = []
    real = refine.refine

    def spy(start, *args, **kwargs):
        orders.append(len(start) - 1)
        return real(start, *args, **kwargs)

    monkeypatch.setattr(refine, "refine", spy)
    result = ident.identify(ident.Record(t, u, control_response(truth, t, u)))
    assert sorted(set(orders)) == [1, 2]
    np.testing.assert_allclose(result.model.a, truth, rtol=1e-9)
    assert result.ladder[2].refined_a is None and result.ladder[1].refined_a is not None


def test_a_moment_start_with_a_pole_the_samples_cannot_see_is_not_used() -> None:
    from ident.ladder import _start
    from ident.results import Rung

    below = (1.0, 0.11, 0.0063)
    seen = Rung(3, (1.0, 0.11, 0.0063, 1e-5), None, True, None)  # poles within 20 / h
    unseen = Rung(3, (1.0, 0.11, 0.0063, 1e-13), None, True, None)
    assert _start(seen, below, 1e-3) == seen.a
    assert _start(unseen, below, 1e-3) == (*below, 0.0063e-3)
    assert _start(unseen, None, 1e-3) == unseen.a  # order 1 has nothing below it


def test_failed_refinement_falls_back_to_the_moments(monkeypatch) -> None:
    from ident import refine

    def broken(*args, **kwargs):
        raise np.linalg.LinAlgError("singular")

    monkeypatch.setattr(refine, "refine", broken)
    t = np.arange(0.0, 12.0, DT)
    u = ramp(t, 0.5, 1.0, start_s=1.0)
    r = ident.identify(ident.Record(t, u, control_response(A2, t, u)))
    assert r.method == "refined" and r.uncertainty is None
    assert any("refinement failed" in w for w in r.warnings)
    np.testing.assert_allclose(r.model.a, A2, rtol=1e-6)


def test_cli_method_and_json(tmp_path: Path, capsys) -> None:
    t, u, _, _, (y,) = noisy_records(A2, 1, 0.01, seed=9)
    path = tmp_path / "rec.csv"
    np.savetxt(path, np.column_stack([t, u, y]), delimiter=",", header="t,u,y", comments="")
    assert main(["identify", str(path), "--order", "2", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["method"] == "refined" and len(doc["uncertainty"]["a_std"]) == 3
    assert doc["ladder"][1]["bic"] is not None
    assert main(["identify", str(path), "--order", "2", "--method", "moments", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["method"] == "moments" and doc["uncertainty"] is None
    assert main(["identify", str(path), "--order", "2"]) == 0
    table = capsys.readouterr().out
    assert "[refined]" in table and "95%" in table and "+-" in table
