"""Hypothesis strategies for records of every shape and scale a careless or hostile caller
could hand ``ident.identify``: shared by ``tests/test_faults.py`` and
``bench/fuzz_ident.py``."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
anything = st.floats(allow_nan=True, allow_infinity=True, width=64)
scales = st.sampled_from([1.0] * 8 + [-1.0, 1e-300, 1e-120, 1e-9, 1e9, 1e120, 1e300, 5e-324])
"""Mostly unscaled, so most records reach the deep end of ``identify``."""
KINDS = ("ramp", "step", "first sample", "random", "constant", "huge", "reversed", "spiky",
         "noisy", "duplicate times", "jitter")  # fmt: skip


@st.composite
def records(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = draw(st.integers(min_value=0, max_value=600))
    kind = draw(st.sampled_from(KINDS))
    if kind == "random":
        values = anything if draw(st.booleans()) else finite
        t = np.asarray(draw(st.lists(values, min_size=n, max_size=n)), dtype=float)
        u = np.asarray(draw(st.lists(values, min_size=n, max_size=n)), dtype=float)
        y = np.asarray(draw(st.lists(values, min_size=n, max_size=n)), dtype=float)
        return t, u, y
    h0 = draw(st.floats(min_value=1e-6, max_value=10.0))
    t_scale, u_scale, y_scale = abs(draw(scales)), draw(scales), draw(scales)
    tau = draw(st.floats(min_value=1e-3, max_value=1e3))
    zeta = draw(st.floats(min_value=0.05, max_value=3.0))
    rng = np.random.default_rng(draw(st.integers(min_value=0, max_value=2**32 - 1)))
    with np.errstate(all="ignore"):  # the generator may overflow: inf is a fair input too
        t = np.arange(n) * h0
        span = t[-1] if n else 1.0
        start = 0.0 if kind == "first sample" else span / 8
        ramp = max(span / 4, 1e-300) if kind != "step" else 0.0
        u = np.clip((t - start) / ramp, 0, 1) if ramp else (t >= start).astype(float)
        # A second-order response of the ramp (a cheap closed form is not needed: any
        # smooth lagging curve will do for a fuzz input).
        lag = np.clip((t - start) / max(tau * span / 100, 1e-300), 0, None)
        y = u * (1 - np.exp(-lag) * np.cos(np.sqrt(max(1 - zeta**2, 0)) * lag))
        if kind == "constant":
            y = np.full(n, 2.0)
        if kind == "huge":
            y = y * 1e308
        if kind == "spiky" and n:
            y[rng.integers(0, n, max(n // 20, 1))] += rng.normal(0, 10, max(n // 20, 1))
        if kind == "noisy":
            y = y + rng.normal(0, draw(st.floats(min_value=1e-6, max_value=1.0)), n)
        t, u, y = t * t_scale, u * u_scale, y * y_scale
        if kind == "reversed":
            t = t[::-1].copy()
        if kind == "duplicate times" and n > 3:
            t[n // 2] = t[n // 2 - 1]
        if kind == "jitter" and n:
            t = t + rng.uniform(0, 0.3, n) * (h0 * t_scale)
    return t, u, y
