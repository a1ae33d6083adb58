"""The all-pole model W(s) = 1 / (a_n s^n + ... + a_1 s + a_0) and its simulation."""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, NamedTuple

import numpy as np
from scipy.linalg import blas, expm, lapack

if TYPE_CHECKING:
    import control

from ident.errors import ModelError


@dataclass(frozen=True)
class AllPoleModel:
    """Coefficients ``a = (a_0, ..., a_n)`` of W(s) = 1 / sum a_i s^i, checked when built.

    Input and output units are those of the record, so the static gain K = 1/a_0 carries
    them (m/s per m/s for a velocity drive's setpoint).
    """

    a: tuple[float, ...]

    def __post_init__(self) -> None:
        try:
            a = tuple(float(v) for v in self.a)
        except (TypeError, ValueError) as exc:
            raise ModelError(f"coefficients must be numbers: {exc}") from None
        if len(a) < 2:
            raise ModelError(f"an all-pole model needs a_0 and a_1 at least, got {len(a)}")
        if not all(np.isfinite(a)):
            raise ModelError(f"coefficients must be finite, got {a}")
        if a[0] == 0 or a[-1] == 0:
            raise ModelError(f"a_0 and a_n must be non-zero, got a_0={a[0]}, a_n={a[-1]}")
        object.__setattr__(self, "a", a)

    @property
    def order(self) -> int:
        return len(self.a) - 1

    @property
    def gain(self) -> float:
        """Static gain K = 1/a_0 (eq. 6 read backwards)."""
        return 1.0 / self.a[0]

    def dcgain(self) -> float:
        return self.gain

    def normalized(self) -> tuple[float, ...]:
        """(1, a_1/a_0, ..., a_n/a_0): the denominator of eq. (33); (1, b, a) for order 2."""
        return tuple(v / self.a[0] for v in self.a)

    @property
    def a1_over_a0_s(self) -> float:
        """a_1/a_0: the delay of the ramp response behind K x(t) in steady ramp. With a dead
        time Td the lag T_eq is this plus Td (``IdentResult.t_eq_s``)."""
        return self.a[1] / self.a[0]

    @property
    def wn_rad_s(self) -> float | None:
        """Natural frequency of eq. (36), for order 2 with a_0 a_2 > 0; else None."""
        if self.order != 2 or self.a[0] * self.a[2] <= 0:
            return None
        return float(np.sqrt(self.a[0] / self.a[2]))

    @property
    def zeta(self) -> float | None:
        """Damping ratio of eq. (36), for order 2 with a_0 a_2 > 0; else None."""
        if self.order != 2 or self.a[0] * self.a[2] <= 0:
            return None
        return float(self.a[1] / (2 * np.sqrt(self.a[0] * self.a[2])))

    def poles(self) -> np.ndarray:
        return np.roots(self.a[::-1])

    def is_stable(self) -> bool:
        """All poles in the open left half-plane. Up to order 4 by the Hurwitz conditions:
        all coefficients of one sign, and from order 3 a_1 a_2 > a_0 a_3, at order 4
        a_1 a_2 a_3 > a_0 a_3^2 + a_1^2 a_4 (exact, where the computed roots of a marginal
        model sit at +-1e-17, and a tenth of their time); above, by the roots."""
        a = self.a if self.a[-1] > 0 else tuple(-v for v in self.a)
        if len(a) > 5:
            return bool(np.all(self.poles().real < 0))
        if not all(v > 0 for v in a):
            return False
        if len(a) == 4:
            return a[1] * a[2] > a[0] * a[3]
        if len(a) == 5:
            return a[1] * a[2] * a[3] > a[0] * a[3] ** 2 + a[1] ** 2 * a[4]
        return True

    def slowest_time_constant_s(self) -> float:
        """1 / (smallest decay rate of the poles): how long the tail takes to fade."""
        rate = float(np.min(np.abs(self.poles().real)))
        return np.inf if rate == 0 else 1.0 / rate

    def to_control(self) -> control.TransferFunction:
        import control  # python-control pulls in matplotlib: only for who asks for it

        return control.tf([1.0], list(self.a[::-1]))

    def simulate(
        self, t_s: np.ndarray, u: np.ndarray, hold: Hold = "foh", delay_s: float = 0.0
    ) -> np.ndarray:
        """Response from rest to ``u`` on the equally spaced times ``t_s``.

        ``hold`` says what the input does between samples: ``"foh"``, linear (exact for a
        ramp whose corners lie on samples), or ``"zoh"``, held (steps, staircases). An input
        delay ``delay_s`` shifts the input; at rest before the record.
        """
        t = np.asarray(t_s, dtype=float)
        u = np.asarray(u, dtype=float)
        if t.ndim != 1 or t.shape != u.shape or t.size < 2:
            raise ValueError("t_s and u must be 1-D arrays of equal length >= 2")
        steps = np.diff(t)
        if not np.allclose(steps, steps[0], rtol=1e-6, atol=0):
            raise ValueError("t_s must be equally spaced")
        return simulate_states(self.a, float(steps[0]), u, states=1, hold=hold,
                               delay_s=delay_s)[0]  # fmt: skip


Hold = Literal["foh", "zoh"]
HOLDS: tuple[Hold, ...] = ("foh", "zoh")


def delayed(u: np.ndarray, h: float, delay_s: float) -> np.ndarray:
    """u(t - Td) on the same grid, linear between samples, at rest (u[0]) before the start:
    the delayed input of a first-order hold."""
    if delay_s <= 0:
        return u
    t = np.arange(u.size) * h
    return np.interp(t - delay_s, t, u, left=u[0])


def _shift(u: np.ndarray, k: int) -> np.ndarray:
    """u_(j - k), with u_0 before the start (at rest)."""
    if k <= 0:
        return u
    if k >= u.size:
        return np.full_like(u, u[0])
    return np.concatenate((np.full(k, u[0]), u[:-k]))


def delayed_samples(u: np.ndarray, h: float, delay_s: float, hold: Hold) -> np.ndarray:
    """The delayed input's value at each sample time (what drives y' there)."""
    if hold == "foh":
        return delayed(u, h, delay_s)
    d, tau = divmod(max(delay_s, 0.0), h)
    return _shift(u, int(d) + (1 if tau > 1e-12 * h else 0))


def _solve_in_place(pole: complex, x: np.ndarray) -> np.ndarray:
    """x_(k+1) += pole x_k, k = 0, 1, ...: the forward substitution of a unit lower
    bidiagonal system (BLAS ``ztbsv``, or ``dtbsv`` for a real row and pole), over ``x``
    itself (a contiguous row): what ``lfilter([0, 1], [1, -pole], drive, zi=[x_0])`` gives
    for x_(k+1) = drive_k, without importing ``scipy.signal`` (most of a second of every rig
    process's start-up, tens of seconds in an emulated VM). The band's storage is kept per
    thread, length and type (its diagonal is never read)."""
    n = x.size
    bands = _bands.__dict__
    band = bands.get((n, x.dtype.char))
    if band is None:
        if len(bands) >= 8:  # records of many lengths: keep the storage bounded
            bands.clear()
        band = bands[n, x.dtype.char] = np.zeros((2, n), dtype=x.dtype)
    band[1] = -pole
    solve = blas.ztbsv if x.dtype.kind == "c" else blas.dtbsv
    solved = solve(1, band, x, lower=1, diag=1, overwrite_x=1)
    if solved is not x and not np.shares_memory(solved, x):  # f2py made a copy after all
        x[:] = solved
    return x


_bands = threading.local()
"""Per thread: length -> the (2, length) band ``_solve_in_place`` fills (the identification
can run in a settling check's thread beside the loop's)."""


def _complex_schur(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``scipy.linalg.schur(phi, output="complex")``, the same LAPACK call (``zgees``) and
    the same numbers, without the wrapper's checks and workspace query: a quarter of the
    time on these few-state matrices, at every simulation."""
    T, _, _, U, _, info = lapack.zgees(_no_sort, phi.astype(complex))
    if info != 0:
        raise np.linalg.LinAlgError("Schur form not found. Possibly ill-conditioned.")
    return T, U


def _no_sort(_: complex) -> None:
    return None


def _discrete(F: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """expm of the augmented matrix [[A h, B h, 0], [0, 0, 1], [0, 0, 0]]: Phi and the
    responses to a held and to a unit-ramp input over the interval."""
    M = expm(F)
    return M[:n, :n], M[:n, n], M[:n, n + 1]


def simulate_states(
    a: tuple[float, ...] | np.ndarray,
    h: float,
    u: np.ndarray,
    states: int | None = None,
    hold: Hold = "foh",
    delay_s: float = 0.0,
) -> np.ndarray:
    """Exact discretisation of 1/A(s) from rest: the first ``states`` companion states
    (y, y', ..., y^(n-1)), one row each.

    With the companion state z and F = [[A, B, 0], [0, 0, 1], [0, 0, 0]], expm(F h) gives
    z_(k+1) = Phi z_k + G1 u_k + G2 (u_(k+1) - u_k) for a first-order hold; a zero-order
    hold keeps G1 alone. A delay Td = d h + tau splits each interval of a held input at
    tau: z_(k+1) = Phi z_k + e^(A (h - tau)) G1(tau) u_(k-d-1) + G1(h - tau) u_(k-d), exact;
    the first-order hold's delayed input is interpolated on the grid.
    In the complex Schur basis of Phi, balanced, the recursion is triangular: n first-order
    recursions (``_solve_in_place``), each well conditioned, where one polynomial filter of
    order 4 with poles clustered near z = 1 (fast sampling, repeated poles) would lose most
    of its digits. Poles in complex pairs far enough apart take the eigenbasis instead
    (``_conjugate_basis``): diagonal, a pair's two modes conjugate, one recursion for both.
    The derivatives s^i y are what the refinement's sensitivities need.
    """
    n = len(a) - 1
    return _rows(_modes(a, h, u, hold, delay_s), range(n if states is None else states))


def simulate_sensitivities(
    a: tuple[float, ...] | np.ndarray,
    h: float,
    u: np.ndarray,
    states: int,
    hold: Hold = "foh",
    delay_s: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The first ``states`` (>= 1) companion states of 1/A(s) (as ``simulate_states``) and
    s^i / A(s)^2 u for i = 0..n (what the refinement's sensitivities dy/da_i are, negated),
    from one simulation.

    1/A(s)^2 is 1/A(s) run twice, the second driven by the first's y: one exact
    discretisation of that cascade, whose Phi is [[Phi_A, 0], [Gamma, Phi_A]], in the Schur
    basis of Phi_A for both halves. That is 2n recursions where 1/A(s) and then A(s)^2 on
    its own took 3n, and the repeated poles of A(s)^2 are never a Schur form's problem. The
    last, s^n / A^2 u, is (y - a_0 x - ... - a_(n-1) s^(n-1) x) / a_n with x = u / A^2.
    """
    n = len(a) - 1
    modes = _modes(a, h, u, hold, delay_s, cascade=True)
    rows = _rows(modes, [*range(states), *range(n, 2 * n)])
    own, second = rows[:states], rows[states:]
    highest = own[0] - sum(a[i] * second[i] for i in range(n))
    highest /= a[n]
    return own, np.vstack((second, highest))


def simulate_with_end_state(
    a: tuple[float, ...] | np.ndarray, h: float, u: np.ndarray, hold: Hold = "foh"
) -> tuple[np.ndarray, np.ndarray]:
    """y from rest, and every companion state at the last sample (what the truncation check
    extrapolates the tail from), from one simulation."""
    modes = _modes(a, h, u, hold, 0.0)
    last = modes._replace(xi=modes.xi[:, -1:], u_out=modes.u_out[-1:])
    return _rows(modes, [0])[0], _rows(last, range(len(a) - 1))[:, 0]


class _Modes(NamedTuple):
    xi: np.ndarray
    """The Schur-basis states, one row each: n, or 2n for the cascade (block by block)."""
    V: np.ndarray
    """Back to the companion basis, for each block of n: z = q_out u_out + Re(V xi)."""
    q_out: np.ndarray
    u_out: np.ndarray
    mirrored: frozenset[int] = frozenset()
    """Rows (within a block) that are the row before's conjugate, as are their columns of
    V: the two together give twice the first's real part."""


def _companion_f(a: tuple[float, ...] | np.ndarray, h: float, cascade: bool) -> np.ndarray:
    """F of ``simulate_states`` for 1/A(s), or for the cascade 1/A(s) 1/A(s) (its second
    companion block driven by the first's y)."""
    n = len(a) - 1
    m = 2 * n if cascade else n
    row = -np.asarray(a[:-1], dtype=float) / a[-1]
    F = np.zeros((m + 2, m + 2))
    for start in range(0, m, n):
        F[start : start + n - 1, start + 1 : start + n] = np.eye(n - 1)
        F[start + n - 1, start : start + n] = row
    F[n - 1, m] = 1.0 / a[-1]
    if cascade:
        F[m - 1, 0] = 1.0 / a[-1]  # the second block's input is the first's y
    F[m, m + 1] = 1.0 / h  # the ramp state rises by 1 over one step
    return F


def _modes(
    a: tuple[float, ...] | np.ndarray,
    h: float,
    u: np.ndarray,
    hold: Hold,
    delay_s: float,
    cascade: bool = False,
) -> _Modes:
    if hold not in HOLDS:
        raise ValueError(f"hold must be one of {', '.join(HOLDS)}, got {hold!r}")
    n = len(a) - 1
    F = _companion_f(a, h, cascade)
    m = F.shape[0] - 2
    phi, g1, q = _discrete(F * h, m)
    taps: list[tuple[np.ndarray, np.ndarray]]
    if hold == "foh":
        ud = delayed(u, h, delay_s)
        # w_k = z_k - q u_k: w_(k+1) = Phi w_k + (Phi q + g1 - q) u_k; at rest w_0 = -q u_0.
        taps = [(phi @ q + g1 - q, ud)]
        x_start, q_out, u_out = -q * ud[0], q, ud
    else:
        d, tau = divmod(max(delay_s, 0.0), h)
        d = int(d)
        if tau <= 1e-12 * h:
            taps = [(g1, _shift(u, d))]
        else:
            phi_rest, g_rest, _ = _discrete(F * (h - tau), m)
            _, g_tau, _ = _discrete(F * tau, m)
            taps = [(phi_rest @ g_tau, _shift(u, d + 1)), (g_rest, _shift(u, d))]
        x_start, q_out, u_out = np.zeros(m), np.zeros(m), u
    if not np.isfinite(phi).all():  # LAPACK would print its complaint to stderr
        raise ValueError("array must not contain infs or NaNs")
    # Balanced first: the companion states differ in scale by powers of the bandwidth, and
    # the Schur form's backward error, small against the largest entry, would otherwise
    # shift clustered poles far enough to cost the response digits. The scaling is by
    # powers of 2, exact.
    balanced, _, _, scale, _ = lapack.dgebal(phi[:n, :n], scale=1, permute=0)
    T, U = _complex_schur(balanced)
    mirrored: frozenset[int] = frozenset()
    if not (T.imag.any() or U.imag.any()):
        # Real poles whose Schur form came out real (an order-1 model always does): the
        # same recursions in real arithmetic, half the work.
        T, U = T.real.copy(), U.real.copy()
        U_inv = U.T
    elif u.size * (m // n) >= EIGEN_MIN_SAMPLES and (eigen := _conjugate_basis(balanced)):
        T, U, U_inv, mirrored = eigen
    else:
        U_inv = U.conj().T
    W = U_inv / scale  # companion state -> Schur (or eigen) state, per block
    V = U * scale[:, None]  # and back

    def to_schur(x: np.ndarray) -> np.ndarray:
        return (W @ x.reshape(-1, n).T).T.reshape(-1)

    bxs = [(to_schur(b), v) for b, v in taps]
    x0 = to_schur(x_start)
    # The cascade's second block is driven by the first's states through Gamma, full in
    # the Schur basis; within a block T is upper triangular (diagonal in the eigenbasis).
    gamma = W @ phi[n:, :n] @ V if cascade else None
    coupled = not mirrored
    xi = np.empty((m, u.size), dtype=T.dtype)
    # Elementwise sums, not `@`: a threaded BLAS call on these long rows costs ms of thread
    # wake-up on a 2-core machine for microseconds of arithmetic. Each row's drive is built
    # where its solution goes, shifted by a sample (x_(k+1) takes drive_k), and solved there.
    for block in range(0, m, n):
        for i in range(n - 1, -1, -1) if coupled else range(n):
            row = xi[block + i]
            if i in mirrored:  # a real input's mode of conj(pole) is the conjugate one's
                np.conjugate(xi[block + i - 1], out=row)
                continue
            row[0] = x0[block + i]
            body = row[1:]
            np.multiply(bxs[0][1][:-1], bxs[0][0][block + i], out=body)
            for bx, v in bxs[1:]:
                body += bx[block + i] * v[:-1]
            for j in range(i + 1, n) if coupled else ():
                _add_scaled(body, T[i, j], xi[block + j, :-1])
            if block:
                for j in range(n):
                    _add_scaled(body, gamma[i, j], xi[j, :-1])
            _solve_in_place(T[i, i], row)
    return _Modes(xi, V, q_out, u_out, mirrored)


EIGEN_MIN_SAMPLES = 3000
"""Samples a recursion must run over (per block: the cascade has two) before the recursion
the eigenbasis saves pays for finding it (some 25 us; a recursion some 9 ns a sample):
shorter records, as a drive's 5 ms cycle gives, keep the Schur basis."""

EIGEN_CONDITION_LIMIT = 100.0
"""Largest 1-norm condition number of the eigenvectors for which ``_modes`` works in the
eigenbasis (its rounding grows with it: some 1e-14 of the response here); a pair nearer a
repeated pole than that (a damping ratio above about 0.99: 19 at 0.7, 96 at 0.99, 960 at
0.9999) keeps the Schur basis."""


def _conjugate_basis(
    phi: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, frozenset[int]] | None:
    """For poles in complex pairs, the eigenbasis of ``phi``: diagonal, and each pair's
    second vector the first's conjugate (LAPACK's ``dgeev`` builds them so), so a real
    input's modes come in conjugate pairs and one recursion gives both, where the Schur
    basis, triangular, needs one for each pole. Returns (diagonal, vectors, their inverse,
    the indices whose mode is the one before's conjugate), or None where the vectors are
    too near parallel to work in (``EIGEN_CONDITION_LIMIT``) or not paired exactly."""
    # Whatever goes wrong here (no convergence, near-parallel vectors overflowing their
    # inverse) only means the Schur basis: nothing raises, under any errstate.
    with np.errstate(all="ignore"):
        try:
            w, v = np.linalg.eig(phi)
        except np.linalg.LinAlgError:
            return None
        if w[-1].imag > 0:  # a pair's first with no second: not a real matrix's
            return None
        mirrored = []
        for i in range(w.size - 1):
            if w[i].imag > 0:
                conjugate = w[i + 1] == w[i].conjugate()
                if not (conjugate and np.array_equal(v[:, i + 1], v[:, i].conj())):
                    return None
                mirrored.append(i + 1)
        if not mirrored:
            return None
        try:
            v_inv = np.linalg.inv(v)
        except np.linalg.LinAlgError:
            return None
        condition = np.abs(v).sum(axis=0).max() * np.abs(v_inv).sum(axis=0).max()
    if not condition <= EIGEN_CONDITION_LIMIT:  # NaN too
        return None
    return np.diag(w), v, v_inv, frozenset(mirrored)


def _add_scaled(y: np.ndarray, factor: complex, x: np.ndarray) -> None:
    """y += factor x in place (BLAS ``zaxpy`` or ``daxpy``: no temporary row)."""
    out = (blas.zaxpy if y.dtype.kind == "c" else blas.daxpy)(x, y, a=factor)
    if out is not y and not np.shares_memory(out, y):  # f2py made a copy after all
        y[:] = out


def _rows(modes: _Modes, states: Sequence[int]) -> np.ndarray:
    """The companion states ``states`` (block by block, n a block) from the modes."""
    xi, V, q_out, u_out, mirrored = modes
    n = V.shape[0]
    out = np.empty((len(states), u_out.size))
    for o, state in enumerate(states):
        block, r = divmod(state, n)
        z = q_out[state] * u_out
        for j in range(n):
            if j in mirrored:
                continue
            factor = 2.0 * V[r, j] if j + 1 in mirrored else V[r, j]
            z = z + (factor * xi[block * n + j]).real
        out[o] = z
    return out
