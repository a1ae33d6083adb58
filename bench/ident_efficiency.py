"""How close ``ident`` comes to the Cramer-Rao bound, against SRIVC: Monte Carlo over noisy
records, side by side on the same records.

Cases: the paper's Table 2 systems (their ramp times), a 3rd-order system
(s + 1)^2 (0.5 s + 1), and the flying saw's load mode (eq. 41). Inputs, each a record of 20
slowest time constants: ``ramp`` (the ramp starts after 1 s at rest: the output offset is
unknown and fitted), ``ramp at rest`` (from the first sample, the paper's setting: the
offset is known to be 0), ``step at rest`` (held from the first sample). White noise of 1%
and 3% of y(inf), ``--records`` per cell (default 300), seeded; the same records for every
method. Per cell: the CRLB standard deviation of each coefficient for the problem as posed
(``ident.crlb``, the offset a parameter only where the record has samples before the
input moves), and for ``ident``'s refined and moment methods and for SRIVC (Young's
simplified refined instrumental variable method for continuous-time models, written here
from its published algorithm: prefilter 1/A(s), instruments from the auxiliary model, IV
regression, iterate; started, like ``ident``'s refinement, from the moment estimate) the
RMSE / CRLB per coefficient at the true order, the share of records whose freely chosen
order (``ident``: its BIC; SRIVC: BIC over its fits) is the true one, and refused settled
records. Then the noise-free error of each method, and the median time of one fixed-order
fit on the saw's record and on a 3rd-order 10,001-sample record.
Targets for the refined method: RMSE / CRLB <= 1.1 on every coefficient, the right order in
>= 98% of records, no refusal, noise-free error <= 1e-9, faster than SRIVC at fixed order.
Run: ``.venv/bin/python bench/ident_efficiency.py [--records N] [--quick] [--cases NAME]``.
"""

from __future__ import annotations

# isort: off
import ramprig_configs  # noqa: F401  (before numpy: one BLAS thread, as the rig runs)

# isort: on
import argparse
import csv
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import ident
from ident.model import simulate_states

DATA = Path(__file__).resolve().parent.parent / "tests" / "data" / "paper_table2_systems.csv"
NOISE_LEVELS = (0.01, 0.03)
INPUTS = ("ramp", "ramp at rest", "step at rest")
PRE_S = 1.0


@dataclass(frozen=True)
class Case:
    name: str
    a: tuple[float, ...]
    ramp_time_s: float
    dt_s: float

    @property
    def slowest_s(self) -> float:
        return float(1.0 / np.min(-np.roots(self.a[::-1]).real))


def cases() -> list[Case]:
    out = []
    with DATA.open() as fh:
        for row in csv.DictReader(fh):
            a = (float(row["a0"]), float(row["a1"]), float(row["a2"]))
            out.append(Case(f"table2 a={a}", a, float(row["ramp_time_s"]), 0.01))
    out.append(Case("3rd order (s+1)^2(0.5s+1)", (1.0, 2.5, 2.0, 0.5), 0.5, 0.01))
    out.append(Case("flying saw load mode", (1.0, 2 * 0.7 / 12.55, 1 / 12.55**2), 0.35, 0.002))
    return out


def record_for(case: Case, kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, str, bool]:
    """(t, u, y noise-free, hold, offset unknown) for an input kind."""
    length = max(20 * case.slowest_s, 20 * case.ramp_time_s)
    pre = PRE_S if kind == "ramp" else 0.0
    t = np.arange(0.0, pre + length, case.dt_s)
    if kind == "step at rest":
        u = np.ones(t.size)
        hold = "zoh"
    else:
        u = np.clip((t - pre) / case.ramp_time_s, 0.0, 1.0)
        hold = "foh"
    y = simulate_states(case.a, case.dt_s, u, states=1, hold=hold)[0]
    return t, u, y, hold, kind == "ramp"


# -- SRIVC ------------------------------------------------------------------------------------


def _filtered(alpha: np.ndarray, h: float, x: np.ndarray, hold: str) -> np.ndarray:
    """s^i / A(s) x for i = 0..n (A monic with coefficients alpha_0..alpha_(n-1), 1)."""
    a = np.concatenate((alpha, [1.0]))
    n = a.size - 1
    states = simulate_states(tuple(a), h, x, states=n, hold=hold)
    top = x - a[:-1] @ states  # s^n / A = 1 - sum alpha_i s^i / A
    return np.vstack((states, top))


@np.errstate(over="ignore", invalid="ignore", divide="ignore")
def srivc(
    t: np.ndarray,
    u: np.ndarray,
    y: np.ndarray,
    hold: str,
    n: int,
    start: tuple[float, ...],
    offset: bool,
    iterations: int = 30,
) -> tuple[np.ndarray, float]:
    """Young's SRIVC for y = b0 / A(s) u (+ c): returns (a_0..a_n of 1/(sum a_i s^i), RSS).
    An iteration that diverges (a wild model on a noisy record) ends in inf or NaN, which
    the RSS and the order choice judge: no numpy warning a record."""
    h = float(t[1] - t[0])
    a = np.asarray(start, dtype=float)
    alpha, b0 = a[:-1] / a[-1], 1.0 / a[-1]
    theta = np.concatenate((alpha[::-1], [b0]))
    ones = np.ones_like(u)
    for _ in range(iterations):
        x_hat = b0 * simulate_states(tuple(np.concatenate((alpha, [1.0]))), h, u, states=1,
                                     hold=hold)[0]  # fmt: skip
        yf = _filtered(alpha, h, y, "foh")
        xf = _filtered(alpha, h, x_hat, "foh")
        uf = _filtered(alpha, h, u, hold)[0]
        phi = [-yf[i] for i in range(n - 1, -1, -1)] + [uf]
        zeta = [-xf[i] for i in range(n - 1, -1, -1)] + [uf]
        if offset:
            # y = b0/A u + c: A(s)/A_j(s) c, which is c itself once A_j = A.
            phi.append(ones)
            zeta.append(ones)
        P, Z = np.column_stack(phi), np.column_stack(zeta)
        new = np.linalg.solve(Z.T @ P, Z.T @ yf[n])
        alpha_new, b0_new = new[:n][::-1], new[n]
        converged = np.max(np.abs(new[: n + 1] - theta) / np.abs(new[: n + 1])) < 1e-10
        theta, alpha, b0 = new[: n + 1], alpha_new, b0_new
        if not np.all(np.roots(np.concatenate((alpha, [1.0]))[::-1]).real < 0):
            break
        if converged:
            break
    a_out = np.concatenate((alpha, [1.0])) / b0
    model_y = simulate_states(tuple(a_out), h, u, states=1, hold=hold)[0]
    resid = y - model_y
    if offset:
        resid = resid - np.mean(resid)
    return a_out, float(resid @ resid)


def moment_start(t, u, y, hold, n, previous=None) -> tuple[float, ...]:
    """SRIVC's start: the moment estimate of order n, else the order below with a fast
    pole added (where the moment estimate of order n is unstable)."""
    try:
        return ident.identify(ident.Record(t, u, y, intersample=hold),
                              ident.Settings(method="moments", order=n,
                                             tail_tolerance=0.5)).model.a  # fmt: skip
    except ident.IdentError:
        if previous is None:
            raise
        h = float(t[1] - t[0])
        start = tuple(previous)
        while len(start) < n + 1:
            start = (*start, start[-1] * h)
        return start


def srivc_free(t, u, y, hold, offset, max_order=4) -> int:
    """SRIVC's order by BIC over orders 1..max_order."""
    best, best_bic, previous = 0, np.inf, None
    for n in range(1, max_order + 1):
        try:
            with np.errstate(all="ignore"):
                a, rss = srivc(t, u, y, hold, n, moment_start(t, u, y, hold, n, previous),
                               offset)  # fmt: skip
        except (ident.IdentError, np.linalg.LinAlgError, FloatingPointError, ValueError):
            continue
        if not (np.all(np.isfinite(a)) and np.isfinite(rss)):
            continue
        previous = tuple(a)
        p = n + 1 + offset
        bic = t.size * np.log(max(rss, 1e-300) / t.size) + p * np.log(t.size)
        if bic < best_bic:
            best, best_bic = n, bic
    return best


# -- the Monte Carlo ----------------------------------------------------------------------


def run_cell(case: Case, kind: str, noise: float, records: int, seed: int) -> dict:
    t, u, y0, hold, offset = record_for(case, kind)
    n = len(case.a) - 1
    sigma = noise * float(y0[-1])
    bound = np.sqrt(np.diag(ident.crlb(ident.AllPoleModel(case.a), t, u, sigma,
                                       offset=offset, hold=hold)))[: n + 1]  # fmt: skip
    rng = np.random.default_rng(seed)
    est: dict[str, list[np.ndarray]] = {"refined": [], "moments": [], "srivc": []}
    right = {"refined": 0, "srivc": 0}
    refused = {"refined": 0, "moments": 0}
    judged = 0
    for _ in range(records):
        y = y0 + sigma * rng.standard_normal(t.size)
        rec = ident.Record(t, u, y, intersample=hold)
        for method in ("refined", "moments"):
            try:
                fixed = ident.identify(rec, ident.Settings(order=n, method=method))
                est[method].append(np.asarray(fixed.model.a))
                if method == "refined":
                    free = ident.identify(rec, ident.Settings(method=method))
                    right[method] += free.model.order == n
            except ident.errors.NotSettledError:
                refused[method] += 1
            except ident.IdentError:
                pass
        try:
            start = ident.identify(rec, ident.Settings(method="moments", order=n,
                                                       tail_tolerance=0.5)).model.a  # fmt: skip
            est["srivc"].append(srivc(t, u, y, hold, n, start, offset)[0])
        except (ident.IdentError, np.linalg.LinAlgError):
            pass
        if judged < (records if records <= 200 else 100):  # the order choice is the slow part
            right["srivc"] += srivc_free(t, u, y, hold, offset) == n
            judged += 1
    out: dict = {"bound": bound, "n": n}
    for method, values in est.items():
        arr = np.asarray(values) if values else np.full((1, n + 1), np.nan)
        out[method] = np.sqrt(np.mean((arr - np.asarray(case.a)) ** 2, axis=0)) / bound
    out["refined_order"] = right["refined"] / max(len(est["refined"]), 1)
    out["srivc_order"] = right["srivc"] / max(judged, 1)
    out["refused"] = refused
    return out


def noise_free_errors(case: Case) -> dict[str, float]:
    out = {}
    for kind in INPUTS:
        t, u, y, hold, offset = record_for(case, kind)
        n = len(case.a) - 1
        rec = ident.Record(t, u, y, intersample=hold)
        r = ident.identify(rec, ident.Settings(order=n))
        s, _ = srivc(
            t,
            u,
            y,
            hold,
            n,
            ident.identify(
                rec, ident.Settings(method="moments", order=n, tail_tolerance=0.5)
            ).model.a,
            offset,
        )
        free = ident.identify(rec)
        out[kind] = (
            float(np.max(np.abs(np.asarray(r.model.a) - case.a) / np.abs(case.a))),
            float(np.max(np.abs(s - case.a) / np.abs(case.a))),
            free.model.order,
        )
    return out


def timing(case: Case, samples: int | None = None, repeats: int = 7) -> tuple[float, float, int]:
    """Median ms of one fixed-order refined fit and one SRIVC fit (from the moment
    estimate, which both need) on a 1%-noise ramp record."""
    t, u, y0, hold, offset = record_for(case, "ramp")
    if samples is not None:
        dt = (t[-1] - t[0]) / (samples - 1)
        t = t[0] + dt * np.arange(samples)
        u = np.clip((t - PRE_S) / case.ramp_time_s, 0.0, 1.0)
        y0 = simulate_states(case.a, dt, u, states=1)[0]
    y = y0 + 0.01 * y0[-1] * np.random.default_rng(7).standard_normal(t.size)
    rec = ident.Record(t, u, y, intersample=hold)
    n = len(case.a) - 1
    times = {"refined": [], "srivc": []}
    for _ in range(repeats):
        start = time.perf_counter()
        ident.identify(rec, ident.Settings(order=n))
        times["refined"].append(time.perf_counter() - start)
        start = time.perf_counter()
        a0 = ident.identify(rec, ident.Settings(method="moments", order=n,
                                                tail_tolerance=0.5)).model.a  # fmt: skip
        srivc(t, u, y, hold, n, a0, offset)
        times["srivc"].append(time.perf_counter() - start)
    return 1e3 * np.median(times["refined"]), 1e3 * np.median(times["srivc"]), t.size


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=300)
    parser.add_argument("--quick", action="store_true", help="40 records, under 2 minutes")
    parser.add_argument("--cases", nargs="*", help="substrings of case names to run")
    args = parser.parse_args()
    records = 40 if args.quick else args.records
    chosen = [c for c in cases() if not args.cases or any(s in c.name for s in args.cases)]
    if args.quick and not args.cases:
        chosen = [chosen[0], chosen[-2], chosen[-1]]
    start = time.perf_counter()
    missed = 0
    print(f"{records} records per cell, seeded; RMSE / CRLB per coefficient at the true order")
    print(f"{'case':<28}{'input':<14}{'noise':>6}  {'refined':<24}{'SRIVC':<24}"
          f"{'moments':<26}{'order ok: ident/SRIVC':<22}refused")  # fmt: skip
    for ci, case in enumerate(chosen):
        for ki, kind in enumerate(INPUTS):
            for noise in NOISE_LEVELS:
                r = run_cell(
                    case, kind, noise, records, seed=10_000 * ci + 100 * ki + int(1e3 * noise)
                )
                held = bool(np.all(r["refined"] <= 1.1)) and r["refined_order"] >= 0.98 and \
                    not r["refused"]["refined"]  # fmt: skip
                missed += not held

                def fmt(v: np.ndarray) -> str:
                    return "[" + ", ".join(f"{x:.2f}" for x in v) + "]"

                print(
                    f"{case.name[:27]:<28}{kind:<14}{100 * noise:>5.0f}%  {fmt(r['refined']):<24}"
                    f"{fmt(r['srivc']):<24}{fmt(r['moments']):<26}"
                    f"{100 * r['refined_order']:>5.0f}% /{100 * r['srivc_order']:>4.0f}%"
                    f"{'':<10}{r['refused']['refined']}/{r['refused']['moments']}"
                    f"  {'ok' if held else 'MISSED'}"
                )
    print("\nnoise-free: largest relative coefficient error (refined / SRIVC), free order")
    for case in chosen:
        errs = noise_free_errors(case)
        print(f"  {case.name[:27]:<28}" + "  ".join(
            f"{k}: {e[0]:.1e} / {e[1]:.1e}, n={e[2]}" for k, e in errs.items()))  # fmt: skip
        missed += any(e[0] > 1e-9 or e[2] != len(case.a) - 1 for e in errs.values())
    print("\none fixed-order fit, median ms (refined / SRIVC), 1% noise")
    saw = next(c for c in cases() if "saw" in c.name)
    third = next(c for c in cases() if "3rd" in c.name)
    for label, case, samples in (("flying saw", saw, None), ("3rd order", third, 10_001)):
        refined_ms, srivc_ms, n = timing(case, samples)
        print(f"  {label:<12} {n} samples: refined {refined_ms:.1f} ms, SRIVC {srivc_ms:.1f} ms")
        missed += refined_ms >= srivc_ms
    print(f"\n{missed} rows miss the targets ({time.perf_counter() - start:.0f} s)")
    return 1 if missed else 0


if __name__ == "__main__":
    raise SystemExit(main())
