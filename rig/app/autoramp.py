"""Ramps that keep the drive linear: a run that saturates runs again with a longer ramp.

The paper ramps instead of stepping so that the drive stays in its linear range; a model of a
run in which the pump's slew rate (or another limit) acted describes that limit, not the
drive. With ``auto_ramp`` the campaign runs such a speed again with a ramp ``auto_ramp_factor``
times longer (a gentler slope), keeps each saturated try beside the run as
``<run>.saturated-N``, and stops at the first linear run, after ``auto_ramp_tries`` runs, when
the bench's limits (travel, ramp time) allow no longer ramp, or when the drive saturates
while holding the speed (a flow or stroke limit that no ramp relieves).

The slope where saturation starts lies between the steepest linear try and the gentlest
saturated one: that bracket is the drive's measured rate limit, reported with the peak
acceleration the carriage reached while saturated.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ramprig_configs.errors import ConfigError
from rig.app.config import MAX_RAMP_TIME_S, CampaignConfig
from rig.app.run import RunResult, profile_for
from rig.core.codec import RigCodec
from rig.core.recorder import RunRecord
from rig.errors import RigError, one_line

HOLDING_SHARE = 0.1
"""Saturated in this last share of the record: the limit acts at the held speed."""
SLOPE_WINDOW = 9
"""Samples in the least-squares slope that reads the carriage's acceleration."""


@dataclass(frozen=True)
class RampTry:
    """One run of the speed, as commanded and as the drive took it."""

    ramp_time_s: float
    slope_m_s2: float
    saturated_samples: int
    samples: int
    peak_acceleration_m_s2: float | None
    """The carriage's largest measured acceleration while a limit acted."""
    folder: str | None = None
    """Where a saturated try was set aside, beside the run."""


@dataclass
class AutoRamp:
    tries: list[RampTry] = field(default_factory=list)
    """Every run of the speed, the last one the run's own."""
    stopped: str | None = None
    """Why no longer ramp was tried although the last run saturated."""

    @property
    def linear(self) -> bool:
        return bool(self.tries) and self.tries[-1].saturated_samples == 0

    def rate_limit(self) -> dict[str, float | None] | None:
        """The slope bracket where saturation starts, or None when no try saturated."""
        saturated = [t for t in self.tries if t.saturated_samples]
        if not saturated:
            return None
        gentlest = min(saturated, key=lambda t: t.slope_m_s2)
        linear = [t.slope_m_s2 for t in self.tries if not t.saturated_samples]
        peaks = [t.peak_acceleration_m_s2 for t in saturated if t.peak_acceleration_m_s2]
        return {
            "linear_up_to_m_s2": max(linear) if linear else None,
            "saturated_from_m_s2": gentlest.slope_m_s2,
            "peak_acceleration_m_s2": max(peaks) if peaks else None,
        }

    def text(self) -> str:
        """One line for the progress and the warnings."""
        limit = self.rate_limit()
        if limit is None:
            return "linear at the first ramp"
        peak = limit["peak_acceleration_m_s2"]
        reached = "" if peak is None else f", the carriage reached {peak:.2f} m/s^2 saturated"
        if self.linear:
            return (
                f"rate limit between {limit['linear_up_to_m_s2']:.2f} (linear) and "
                f"{limit['saturated_from_m_s2']:.2f} m/s^2 (saturated){reached}; "
                f"linear with a {self.tries[-1].ramp_time_s:.3g} s ramp after "
                f"{len(self.tries)} runs"
            )
        return (
            f"still saturated at {limit['saturated_from_m_s2']:.2f} m/s^2 after "
            f"{len(self.tries)} runs{reached}: {self.stopped}"
        )

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> AutoRamp:
        """As ``as_dict`` wrote it (a finished run read back for ``--resume``)."""
        return cls([RampTry(**t) for t in doc["tries"]], doc.get("stopped"))

    def as_dict(self) -> dict[str, Any]:
        return {
            "tries": [asdict(t) for t in self.tries],
            "linear": self.linear,
            "stopped": self.stopped,
            "rate_limit": self.rate_limit(),
            "note": self.text(),
        }


def ramp_try(run: RunResult, folder: str | None = None) -> RampTry:
    ramp = run.ramp_time_s or 0.0
    return RampTry(
        ramp_time_s=ramp,
        slope_m_s2=run.setpoint_m_s / max(ramp, 1e-9),
        saturated_samples=run.record.saturated_samples,
        samples=len(run.record),
        peak_acceleration_m_s2=peak_acceleration_m_s2(run.record),
        folder=folder,
    )


def peak_acceleration_m_s2(record: RunRecord) -> float | None:
    """The largest |dv/dt| at the saturated samples, from a least-squares slope over
    ``SLOPE_WINDOW`` samples (the velocity is noisy; a difference would read the noise)."""
    if not record.saturated_samples or len(record) < SLOPE_WINDOW:
        return None
    assert record.saturated is not None
    half = SLOPE_WINDOW // 2
    t, y = record.t_s, record.y
    best = 0.0
    for i in np.flatnonzero(record.saturated):
        lo, hi = max(i - half, 0), min(i + half + 1, len(record))
        if hi - lo < 3:
            continue
        tt = t[lo:hi] - t[lo:hi].mean()
        slope = float(np.dot(tt, y[lo:hi] - y[lo:hi].mean()) / np.dot(tt, tt))
        best = max(best, abs(slope))
    return best or None


def next_ramp_time(
    cfg: CampaignConfig, run: RunResult, runs_made: int, codec: RigCodec, travel_m: float
) -> float | str:
    """The next try's ramp time, or why there is none (the run stands as it is)."""
    record = run.record
    assert record.saturated is not None and run.ramp_time_s is not None
    tail = record.saturated[int(len(record) * (1 - HOLDING_SHARE)) :]
    if tail.size and tail.any():
        return (
            "the drive saturates while holding the speed (a flow or stroke limit), which a "
            "longer ramp does not relieve"
        )
    if runs_made >= cfg.auto_ramp_tries:
        return f"auto_ramp_tries = {cfg.auto_ramp_tries} runs made"
    longer = max(run.ramp_time_s, cfg.cycle_s) * cfg.auto_ramp_factor
    if longer > MAX_RAMP_TIME_S:
        return f"a {longer:.3g} s ramp is longer than {MAX_RAMP_TIME_S:g} s"
    try:
        profile_for(cfg, run.line_speed_m_min, codec, travel_m, ramp_time_s=longer)
    except (RigError, ConfigError) as exc:
        return f"a {longer:.3g} s ramp is beyond the bench's limits ({one_line(exc)})"
    return longer
