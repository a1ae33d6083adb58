"""A run's ramp profile: what the rig will command, checked before the first frame.

The set-point, its ramp and hold, the ramp-down, the rest the drive must show, and the
travel it may use on either side; ``check`` refuses what breaks the command limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.errors import RigError

MIN_SETPOINT_STEPS = 10
"""A setpoint below this many steps of the frame's resolution is quantisation, not a ramp."""


class ProfileError(RigError):
    """A ramp profile that breaks the command limits: refused before any frame is sent."""


@dataclass(frozen=True)
class Profile:
    setpoint_m_s: float
    ramp_time_s: float
    cycle_s: float = 0.005
    hold_before_s: float = 0.5
    min_record_s: float = 1.0
    max_record_s: float = 60.0
    deceleration_m_s2: float = 2.0
    settle_check_s: float = 0.25
    rest_band_m_s: float = 0.005
    """The drive is at rest when its measured speed stays inside this band ..."""
    rest_hold_s: float = 0.25
    """... for this long, before it is disabled."""
    rest_timeout_s: float = 5.0
    """After the ramp-down: a drive not at rest by then (or by twice its settling time after
    the ramp-up, if longer) is disabled and the run aborted."""
    travel_m: float = math.inf
    """Travel the carriage may use in this run (ahead of it, the end-stop margin taken off)."""
    travel_behind_m: float = math.inf
    """How far back from where the run began the carriage may go (the travel behind it,
    the end-stop margin taken off): a carriage past it is stopped and disabled at once."""
    response_timeout_s: float = 0.5
    """From the first set-point beyond twice the rest band: a drive whose measured speed has
    not left the band by then is stopped; after the stop it is given as long again at zero
    before the disable. Once stopping, a speed twice the band above its set-point that runs
    flat as long (longer for a drive slow on the way up) has the drive disabled at once."""

    overspeed_ratio: float = 2.0
    """Measured faster than this many times the set-point (and twice the rest band), three
    samples in a row: the run is stopped (``MotionWatch`` says why); 0: never."""
    underspeed_ratio: float = 2.0
    """Measured slower than the set-point over this (and twice the rest band), not rising by
    the band for a window, once the drive has answered its command: the run is stopped; 0:
    never."""

    def check(self, max_setpoint_m_s: float, max_slope_m_s2: float, resolution_m_s: float) -> None:
        """Refuse what the rig must never command; ``resolution_m_s`` is the setpoint's
        step in the command frame (the contract's)."""
        for name in ("overspeed_ratio", "underspeed_ratio"):
            ratio = getattr(self, name)
            if 0 < ratio < 1:
                # Below 1 a healthy drive at its set-point is over (or under) the bound, and
                # the underspeed window would be sized from a zero or negative distance.
                raise ProfileError(
                    f"campaign.{name} = {ratio:g}: a drive at its set-point would be stopped "
                    "for it; give 0 (off) or at least 1"
                )
        if not self.setpoint_m_s > 0:
            raise ProfileError(
                f"setpoint {self.setpoint_m_s:.4g} m/s: line speeds must be positive (the "
                "carriage runs forward from its start position)"
            )
        least = MIN_SETPOINT_STEPS * resolution_m_s
        if self.setpoint_m_s < least:
            raise ProfileError(
                f"setpoint {self.setpoint_m_s:.4g} m/s is below {least:g} m/s "
                f"({MIN_SETPOINT_STEPS} steps of the frame's {resolution_m_s:g} m/s "
                f"resolution, {60 * least:g} m/min)"
            )
        if self.setpoint_m_s > max_setpoint_m_s:
            raise ProfileError(
                f"setpoint {self.setpoint_m_s:.4g} m/s exceeds the limit "
                f"max_setpoint_m_s = {max_setpoint_m_s:g}"
            )
        ramp = max(self.ramp_time_s, self.cycle_s)
        slope = self.setpoint_m_s / ramp
        if slope > max_slope_m_s2 * (1 + 1e-9):
            raise ProfileError(
                f"ramp of {self.setpoint_m_s:.4g} m/s in {self.ramp_time_s:g} s is "
                f"{slope:.4g} m/s^2, steeper than max_slope_m_s2 = {max_slope_m_s2:g}"
            )
        if self.deceleration_m_s2 > max_slope_m_s2 * (1 + 1e-9):
            raise ProfileError(
                f"deceleration {self.deceleration_m_s2:g} m/s^2 is steeper than "
                f"max_slope_m_s2 = {max_slope_m_s2:g}"
            )
        need = self.least_travel_m
        if need > self.travel_m:
            raise ProfileError(
                f"a run at {self.setpoint_m_s:.4g} m/s needs at least {need:.3g} m of travel "
                f"(ramp {self.ramp_time_s:g} s, min_record_s = {self.min_record_s:g} s held, "
                f"ramp-down at {self.deceleration_m_s2:g} m/s^2); the bench leaves "
                f"{self.travel_m:.3g} m: lower the line speed or the hold, or home the carriage "
                "further back"
            )

    @property
    def least_travel_m(self) -> float:
        """The command's distance for the shortest run: ramp, min_record_s held, ramp-down.
        A stable drive travels its DC gain times the command's integral from rest to rest."""
        v = self.setpoint_m_s
        return v * (0.5 * self.ramp_time_s + self.min_record_s) + stop_distance_m(
            v, self.deceleration_m_s2
        )

    def setpoint_at(self, t_since_ramp_s: float) -> float:
        if self.ramp_time_s <= 0:
            return self.setpoint_m_s
        return self.setpoint_m_s * min(max(t_since_ramp_s / self.ramp_time_s, 0.0), 1.0)


def stop_distance_m(velocity_m_s: float, deceleration_m_s2: float) -> float:
    return velocity_m_s * velocity_m_s / (2 * deceleration_m_s2)
