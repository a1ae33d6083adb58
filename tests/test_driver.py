"""The sans-IO driver wired back to back with the sans-IO drive node, no bus (h11's way):
the safe way out of every run, the travel budget, a second master, the settling check."""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import re
import signal
import sys
import threading
import time
from typing import ClassVar

import can
import control
import numpy as np
import pytest
from conftest import read_table
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from plant_sim import LinearConfig, Plant
from plant_sim.config import Faults, Sensor
from plant_sim.node import DriveNode
from rig.core.codec import RigCodec
from rig.core.driver import Driver, Phase
from rig.core.profile import Profile, ProfileError, stop_distance_m
from rig.core.recorder import RunRecord
from rig.io import signals
from rig.io.settle import InlineCheck, ThreadedCheck

CYCLE_S = 0.005
A = (1.0, 0.2, 0.01)  # K = 1, wn = 10 rad/s, zeta = 1


def settled_after(seconds: float):
    """A stand-in for the identification: settled once the record is this long."""
    return lambda record: bool(len(record) and record.t_s[-1] >= seconds)


def profile(**kw) -> Profile:
    base = dict(setpoint_m_s=0.5, ramp_time_s=0.35, hold_before_s=0.2, min_record_s=0.5)
    return Profile(**(base | kw))


class Wire:
    """Driver and drive back to back: every frame one sends, the other receives."""

    def __init__(
        self,
        prof: Profile,
        faults: Faults | None = None,
        settle=None,
        node=DriveNode,
        a=A,
        sensor: Sensor | None = None,
    ) -> None:
        cfg = LinearConfig(a=a, seed=1, faults=faults or Faults(), sensor=sensor or Sensor())
        self.node = node(Plant.from_config(cfg))
        self.driver = Driver(prof, RigCodec(), settle=settle or InlineCheck(settled_after(1.0)))
        self.sent: list[can.Message] = []
        self.received: list[can.Message] = []
        self._inbox = self.node.start(run=0)

    def step(self, extra: list[can.Message] = ()) -> None:
        for frame in [*self._inbox, *extra]:
            self.received.append(frame)
            self.driver.on_frame(frame)
        self._inbox = []
        frames = self.driver.tick()
        now = (self.driver.cycle + 1) * CYCLE_S
        for frame in frames:
            frame.is_rx = False
            self.sent.append(frame)
            self.driver.sent(frame)
            self._inbox += self.node.on_frame(frame, now)
        self._inbox += self.node.poll(now)

    def run(self, max_cycles: int = 20_000, hook=None) -> None:
        for _ in range(max_cycles):
            if self.driver.done:
                return
            self.step(hook(self) if hook else [])
        raise AssertionError("the run did not end")

    def commands(self) -> list[tuple[bool, float]]:
        codec = self.driver.codec
        out = []
        for frame in self.sent:
            cmd = codec.decode_command(frame)
            if cmd is not None:
                out.append((cmd[2], cmd[1]))
        return out


def test_disabled_only_after_the_measured_speed_stayed_at_rest() -> None:
    wire = Wire(profile())
    velocities: list[tuple[int, float]] = []

    def watch(w: Wire) -> list[can.Message]:
        velocities.append((w.driver.cycle, w.node.plant.velocity_m_s))
        return []

    wire.run(hook=watch)
    d = wire.driver
    assert d.outcome.status == "ok" and d.motion.rest_confirmed
    commands = wire.commands()
    assert commands[-1] == (False, 0.0)
    first_disable = max(i for i, (enable, _) in enumerate(commands) if enable) + 1
    # The drive's true velocity over the rest hold (0.25 s = 50 cycles) before the disable.
    hold = [abs(v) for c, v in velocities if first_disable - 50 <= c < first_disable]
    assert len(hold) == 50 and max(hold) <= d.profile.rest_band_m_s
    # Held enabled at zero after the ramp-down until then: more than the hold itself.
    zeros = [i for i, (enable, s) in enumerate(commands) if enable and s == 0.0 and i > 200]
    assert len(zeros) >= 50


def _emergency(node: DriveNode, code: int, detail: int = 0) -> can.Message:
    """An EMCY as the drive would send it (DBC: error code, register, detail)."""
    return node.codec.encode(
        "emergency", {"ErrorCode": code, "ErrorRegister": 1 if code else 0, "FaultDetail": detail}
    )


def test_an_emergency_before_the_run_not_reset_keeps_the_drive_disabled() -> None:
    """The drive reports an error while booting and never resets it: the run ends in ARM,
    every command disabled, with the code in the reason (it used to be ignored, and the
    drive enabled)."""
    wire = Wire(profile())
    emcy = _emergency(wire.node, 0x5000, 7)
    wire.run(hook=lambda w: [emcy] if w.driver.cycle == 0 else [])
    d = wire.driver
    assert d.outcome.status == "aborted"
    # Named as the DBC's value table names it (ErrorCode: Hardware).
    assert "emergency 0x5000 (Hardware, detail 7) before the run" in d.outcome.reason
    assert "not enabled" in d.outcome.reason
    assert all(not enable for enable, _ in wire.commands())


def test_an_emergency_before_the_run_that_the_drive_resets_lets_it_run() -> None:
    wire = Wire(profile())
    emcy, reset = _emergency(wire.node, 0x5000, 7), _emergency(wire.node, 0)
    armed = []

    def hook(w: Wire) -> list[can.Message]:
        if w.driver.cycle == 0:
            return [emcy]
        if w.driver.phase is Phase.ARM and not armed:
            armed.append(w.driver.cycle)
            return [reset]  # the error reset, after ARM's first disabled command
        return []

    wire.run(hook=hook)
    assert armed and wire.driver.outcome.status == "ok"
    assert any(enable for enable, _ in wire.commands())


def test_a_drive_that_never_starts_names_the_emergency_it_sent() -> None:
    """No operational heartbeat in time: the failure says what the drive did report."""
    node = DriveNode(Plant.from_config(LinearConfig(a=A, seed=1)))
    driver = Driver(profile(), RigCodec(), settle=InlineCheck(settled_after(1.0)),
                    boot_timeout_s=0.1)  # fmt: skip
    enabled = []
    for _ in range(100):
        if driver.done:
            break
        if driver.cycle == 3:
            driver.on_frame(_emergency(node, 0x8130, 2))
        for frame in driver.tick():
            cmd = driver.codec.decode_command(frame)
            if cmd is not None:
                enabled.append(cmd[2])
    assert driver.outcome.status == "failed"
    assert driver.outcome.reason == (
        f"no operational heartbeat from node {driver.codec.node_id} within 0.1 s; it reported "
        "emergency 0x8130 (CommandTimeout, detail 2) before the run and has not reset it "
        "(EMCY 0x0000)"
    )
    assert enabled and not any(enabled)


def test_a_creeping_drive_is_disabled_after_the_rest_timeout_and_the_run_aborted() -> None:
    wire = Wire(profile(rest_timeout_s=0.5), Faults(creep_m_s=0.05))
    wire.run()
    d = wire.driver
    assert d.outcome.status == "aborted"
    assert "did not come to rest within" in d.outcome.reason
    assert not d.motion.rest_confirmed and d.rest_problem is not None
    assert wire.commands()[-1] == (False, 0.0)
    assert d.motion.rest_velocity_m_s == pytest.approx(0.05, rel=0.05)  # K = 1: it creeps


class _StuckOffNull(DriveNode):
    """A valve whose spool sticks off its null once it has moved: at rest before the ramp,
    creeping at 0.05 m/s after it."""

    moved = False
    offset_m_s = 0.05

    def _accept(self, enable: bool, setpoint_m_s: float, cycle: int = 0) -> None:
        self.moved = self.moved or setpoint_m_s != 0.0
        super()._accept(enable, setpoint_m_s, cycle)

    def _valve_offset_m_s(self) -> float:
        return self.offset_m_s if self.moved and self.enabled else 0.0


def test_a_carriage_not_at_rest_before_the_ramp_is_not_ramped() -> None:
    """The ramp starts from rest (its travel budget and its record both assume it): a drive
    that creeps at a zero set-point is held there, then disabled, with no set-point ever
    sent; one inside the band ramps at the end of the hold, as it always did."""
    wire = Wire(profile(rest_timeout_s=0.5), Faults(creep_m_s=0.05))
    wire.run()
    d = wire.driver
    assert d.outcome.status == "aborted"
    assert re.fullmatch(
        r"the carriage was not at rest before the ramp \(mean \+0\.0\d+ m/s, scatter "
        r"0\.0\d+ m/s over 40 samples at a set-point of 0, rest band 0\.005 m/s\): a valve "
        r"null offset or a sensor offset; not ramped; the drive did not come to rest within "
        r"0\.5 s .*; disabled anyway",
        d.outcome.reason,
    ), d.outcome.reason
    assert {setpoint for _, setpoint in wire.commands()} == {0.0}
    within = Wire(profile(), Faults(creep_m_s=0.004))  # inside the 5 mm/s band
    within.run()
    assert max(setpoint for _, setpoint in within.commands()) == pytest.approx(0.5)
    assert "not at rest before the ramp" not in within.driver.outcome.reason


def test_a_feedback_noisier_than_the_rest_band_is_told_from_an_offset() -> None:
    """A tacho whose noise (here 0.06 V on 6 V per m/s: 0.01 m/s) scatters wider than the
    5 mm/s band about a carriage at rest is not a valve to adjust: the reason says its
    scatter, not its mean, leaves the band, and the band to widen; the carriage is not
    ramped. A tenth of that noise stays inside the band and ramps as always."""
    wire = Wire(profile(rest_timeout_s=0.5), sensor=Sensor(noise_v=0.06))
    wire.run()
    reason = wire.driver.outcome.reason
    found = re.match(
        r"the measured speed was not still before the ramp \(mean ([-+]0\.\d+) m/s, scatter "
        r"(0\.\d+) m/s over 40 samples at a set-point of 0, rest band 0\.005 m/s\): its "
        r"scatter, not its mean, leaves the band .* widen campaign\.rest_band_m_s",
        reason,
    )
    assert found, reason
    assert abs(float(found[1])) < 0.0025 and float(found[2]) == pytest.approx(0.01, rel=0.3)
    assert {setpoint for _, setpoint in wire.commands()} == {0.0}
    quiet = Wire(profile(), sensor=Sensor(noise_v=0.006))
    quiet.run()
    assert quiet.driver.outcome.status == "ok"
    # An offset just inside the band (4.7 mm/s) that a little noise (0.5 mm/s) takes out of
    # it is an offset: a band of three times that scatter would be narrower than 5 mm/s.
    # (Held at zero for 1 s: this drive takes half a second to creep up to its offset.)
    edge = Wire(profile(rest_timeout_s=0.5, hold_before_s=1.0), Faults(creep_m_s=0.0047),
                sensor=Sensor(noise_v=0.003))  # fmt: skip
    edge.run()
    assert edge.driver.outcome.reason.startswith(
        "the carriage was not at rest before the ramp (mean +0.004"
    ), edge.driver.outcome.reason
    assert "a valve null offset or a sensor offset; not ramped" in edge.driver.outcome.reason


def test_the_rest_timeout_grows_with_a_slow_drive() -> None:
    """Twice the time the response took to settle on the way up, when that is longer: a
    first-order lag of 5 s, which slows down as it should (the stop check lets it be) but
    takes some 13 s to come from 0.06 m/s into the band."""
    wire = Wire(profile(rest_timeout_s=0.2), settle=InlineCheck(settled_after(2.0)),
                a=(1.0, 5.0))  # fmt: skip
    rest_cycles: list[int] = []
    wire.run(hook=lambda w: rest_cycles.append(w.driver.phase is Phase.REST) or [])
    assert sum(rest_cycles) >= 2 * 1.5 / CYCLE_S  # held about 1.65 s after the ramp


def test_a_dead_velocity_feedback_is_stopped_and_its_rest_not_taken_for_confirmed() -> None:
    """A tacho that reads 0 while the carriage follows its command: without the check the
    rig ramped on, blind, to the end of the travel budget, and took the zero for a rest."""
    wire = Wire(profile(), Faults(dead_feedback=True))
    disabled_at: list[float] = []

    def watch(w: Wire) -> list[can.Message]:
        if w.driver.phase is Phase.DISABLE and not disabled_at:
            disabled_at.append(w.node.plant.velocity_m_s)
        return []

    wire.run(hook=watch)
    d = wire.driver
    assert d.outcome.status == "aborted"
    assert d.outcome.reason.startswith(
        "the drive does not follow its command: its measured speed did not leave the rest band "
        "(0.005 m/s) in the 0.5 s since its set-point passed twice the band"
    )
    assert "; the drive's rest was not confirmed (its feedback does not follow" in d.outcome.reason
    assert not d.motion.rest_confirmed and d.rest_problem is not None
    assert d.abort_cycle is not None and d._ramp_cycle is not None
    # The ramp's set-points go up by 0.5 / 70 m/s a cycle from 0: its third, 0.0143 m/s, is
    # the first beyond 0.01, the drive's from the cycle after; then 0.5 s (100 cycles).
    assert d.abort_cycle - d._ramp_cycle == 3 + 100
    commands = wire.commands()
    assert commands[-1] == (False, 0.0)
    # Held at zero the answer time and the rest hold (0.5 + 0.25 s) before the disable:
    # the drive (K = 1, wn = 10, zeta = 1) has long followed the zero set-point by then.
    zeros = [i for i, (enable, s) in enumerate(commands) if enable and s == 0.0 and i > 100]
    assert len(zeros) == 150
    assert abs(disabled_at[0]) < 1e-3


def test_a_slow_ramp_is_not_taken_for_a_drive_that_does_not_answer() -> None:
    """0.01 m/s^2 (a 10 s ramp to 0.1 m/s): 0.5 s into it the set-point is 5 mm/s and this
    drive (T_eq = 0.2 s) reads 3 mm/s, inside the band; the clock starts once the set-point
    is beyond twice the band (1 s in), and by 1.5 s the drive reads 13 mm/s."""
    wire = Wire(profile(setpoint_m_s=0.1, ramp_time_s=10.0))
    wire.run()
    assert wire.driver.outcome.status == "ok", wire.driver.outcome.reason


@pytest.mark.parametrize("lag_s", [0.5, 20.0, 40.0])
def test_a_slow_drive_is_stopped_only_when_it_is_not_seen_to_move(lag_s: float) -> None:
    """A first-order lag T: its response 0.5 s into a 0.35 s ramp to 0.5 m/s is, in
    closed form, a (r(t) - r(t - 0.35)) with r(t) = t - T (1 - exp(-t/T)) and a the ramp's
    slope; stopped exactly when that is still inside the 5 mm/s rest band."""
    slope, t = 0.5 / 0.35, 0.5

    def r(x: float) -> float:
        return x - lag_s * (1 - math.exp(-x / lag_s))

    answer_m_s = slope * (r(t) - r(t - 0.35))
    wire = Wire(profile(rest_timeout_s=30.0), a=(1.0, lag_s))
    wire.run()
    stopped = "does not follow its command" in wire.driver.outcome.reason
    assert stopped == (answer_m_s < 0.005), (answer_m_s, wire.driver.outcome.reason)
    assert stopped == (lag_s == 40.0)  # 4.1 mm/s against 8.1 (T = 20 s) and 220 (T = 0.5 s)
    if not stopped:  # and on the way down the stop check gives the slow drive its time
        assert wire.driver.outcome.status == "ok", wire.driver.outcome.reason


@pytest.mark.parametrize("row", read_table("paper_table2_systems.csv"), ids=lambda r: str(r))
def test_the_papers_systems_stopped_mid_ramp_come_to_rest_unhindered(row: dict) -> None:
    """Stopped half-way up their ramp, the paper's Table 2 systems (T_eq = a_1 / a_0 up to
    4.5 s, 30 times the flying saw's) go on gathering speed for seconds, and then turn
    slowly. With the response time their own time scale asks (3 s; the flying saw's 0.5 s
    is some four times its T_eq) the stop check does not take that for a carriage that
    does not slow down: each comes to rest, and its rest is seen."""
    a = (row["a0"], row["a1"], row["a2"])
    prof = profile(setpoint_m_s=min(1.5 * a[0], 1.6), ramp_time_s=row["ramp_time_s"],
                   response_timeout_s=3.0, overspeed_ratio=0.0, underspeed_ratio=0.0,
                   rest_timeout_s=60.0)  # fmt: skip
    wire = Wire(prof, a=a, settle=InlineCheck(settled_after(30.0)))

    def stop_half_way_up(w: Wire) -> list[can.Message]:
        d = w.driver
        if (
            d._ramp_cycle is not None
            and (d.cycle - d._ramp_cycle) * CYCLE_S >= 0.5 * prof.ramp_time_s
        ):
            d.abort("an outside stop")
        return []

    wire.run(max_cycles=40_000, hook=stop_half_way_up)
    d = wire.driver
    assert (d.outcome.status, d.outcome.reason) == ("aborted", "an outside stop")
    assert d.motion.rest_confirmed and wire.commands()[-1] == (False, 0.0)


class _BackOffNull(_StuckOffNull):
    """The spool sticks the other way: after the ramp it creeps back at 0.05 m/s."""

    offset_m_s = -0.05


def test_a_carriage_creeping_back_is_disabled_at_the_rear_travel_limit() -> None:
    """At a zero set-point only Enable low stops a valve's null offset: with a long rest
    timeout the carriage crept back past where its run began toward the rear end stop,
    watched only ahead. Now it is disabled once 0.05 m behind the start (the drive's true
    position, integrated here from its velocity, not from the rig's feedback)."""
    # A response time long enough that the stop check (which disables such a carriage
    # 0.5 s after it fails to slow down) leaves the rear travel to be seen alone.
    patient = dict(rest_timeout_s=60.0, response_timeout_s=60.0)
    wire = Wire(profile(travel_behind_m=0.05, **patient), node=_BackOffNull)
    position_m = [0.0]

    def watch(w: Wire) -> list[can.Message]:
        if w.driver.enabled:
            position_m.append(position_m[-1] + w.node.plant.velocity_m_s * CYCLE_S)
        return []

    wire.run(hook=watch)
    d = wire.driver
    assert d.outcome.status == "aborted"
    assert re.fullmatch(
        r"rear travel: the carriage went 0\.05\d* m back from where the run began, of the "
        r"0\.05 m behind it \(campaign\.travel_margin_m taken off\); the drive was disabled at "
        r"once, its set-point cut to 0; its rest was not confirmed",
        d.outcome.reason,
    ), d.outcome.reason
    assert wire.commands()[-1] == (False, 0.0)
    assert max(position_m) > 0.3  # it ran forward first (0.33 m), then crept back
    assert -0.06 < min(position_m) < -0.05  # stopped within a cycle or two of the limit
    unbounded = Wire(profile(**patient), node=_BackOffNull)
    unbounded.run()
    assert "did not come to rest within 60 s" in unbounded.driver.outcome.reason


@pytest.mark.parametrize("node", [_StuckOffNull, _BackOffNull])
def test_a_carriage_that_does_not_slow_down_when_stopped_is_disabled(node: type) -> None:
    """A spool stuck off its null after the ramp: at a zero set-point the carriage goes on
    at 0.05 m/s, ahead or back. The rig held it enabled for the whole rest timeout (5 s,
    0.25 m); now the stop check disables it once its speed, twice the band above the
    set-point, has run flat for a window (0.5 s: this drive answered its ramp within
    0.06 s, so the window is not stretched for its lag)."""
    wire = Wire(profile(), node=node)
    enabled_at_zero = [0]

    def watch(w: Wire) -> list[can.Message]:
        if w.driver.phase is Phase.REST:
            enabled_at_zero[0] += 1
        return []

    wire.run(hook=watch)
    d = wire.driver
    assert d.outcome.status == "aborted"
    assert re.match(
        r"the drive does not follow its stop: at a set-point of \+0\.000 m/s its measured speed "
        r"(rose from 0\.0\d+ m/s in [\d.]+ s and then )?ran flat at 0\.0[45]\d m/s for",
        d.outcome.reason,
    ), d.outcome.reason
    assert d.outcome.reason.endswith(
        "a valve stuck open or off its null, or its velocity feedback frozen; the drive was "
        "disabled at once, its set-point cut to 0; its rest was not confirmed"
    )
    assert not d.motion.rest_confirmed
    assert wire.commands()[-1] == (False, 0.0)
    # Ahead, the speed falls by the band every few cycles from the ramp-down (this drive,
    # wn = 10 rad/s, takes some 0.6 s to come down to the creep), then one 0.5 s window at
    # 0.05 m/s. Back, it passes through zero, and a window opens at 0.01 m/s on its way back
    # up, again at each tenth it gains, until it runs flat at 0.05 m/s for a window (twice
    # as long as it gathered speed). Either way well inside the 5 s rest timeout.
    assert 0.5 < enabled_at_zero[0] * CYCLE_S < 2.0
    # A drive that does slow down is not stopped for it (the default drive, noise-free):
    healthy = Wire(profile())
    healthy.run()
    assert healthy.driver.outcome.status == "ok" and healthy.driver.motion.rest_confirmed


class _EnablesLate(DriveNode):
    """A drive that says it is enabled only 30 cycles after it is first enabled (of the
    hold's 40): a pump or a brake that takes its time."""

    def __init__(self, plant: Plant) -> None:
        super().__init__(plant)
        self._enabled_cycles = 0

    def _feedback(self, u: float) -> can.Message | None:
        self._enabled_cycles = self._enabled_cycles + 1 if self.enabled else 0
        shown, self.enabled = self.enabled, self.enabled and self._enabled_cycles > 30
        try:
            return super()._feedback(u)
        finally:
            self.enabled = shown


def test_a_drive_whose_enable_drops_out_has_its_set_point_cut_at_once() -> None:
    """An E-stop mid-hold opens the drive's enable chain: no fault, no EMCY, only its status
    (Enabled 0). The rig used to hold 0.5 m/s against it until the commanded travel ran
    out; now two samples say so and the set-point goes to 0 in one step, so that a drive
    which comes back by itself finds none. One that never says it is enabled is not
    ramped."""
    wire = Wire(profile(), Faults(enable_lost_at_s=1.0))
    wire.run()
    d = wire.driver
    assert d.outcome.status == "aborted"
    assert d.outcome.reason.startswith(
        "the drive reports itself not enabled while commanded enabled (2 samples in a row"
    )
    setpoints = [s for enable, s in wire.commands() if enable]
    cut = next(i for i in range(1, len(setpoints)) if setpoints[i] < setpoints[i - 1])
    assert setpoints[cut - 1] == pytest.approx(0.5) and setpoints[cut] == 0.0
    assert wire.commands()[-1] == (False, 0.0) and d.motion.rest_confirmed
    never = Wire(profile(), Faults(enable_lost_at_s=0.0))
    never.run()
    assert never.driver.outcome.reason.startswith(
        "the drive did not say it is enabled (its status) by the end of the hold at zero "
        "(hold_before_s = 0.2 s)"
    )
    assert {s for _, s in never.commands()} == {0.0}
    # A drive that takes most of the hold to enable (a pump starting) ramps as always.
    slow = Wire(profile(), node=_EnablesLate)
    slow.run()
    assert slow.driver.outcome.status == "ok", slow.driver.outcome.reason


def test_a_drive_that_limits_its_set_point_is_stopped_by_its_echo() -> None:
    """The drive's own speed limit (0.4 m/s) below the run's 0.5: it applies, and echoes,
    0.4. On the default drive at 30 m/min that run was identified (K = 0.785 and T_eq 97 ms
    where the drive has 0.98 and 131 ms), and the compensation commanded 1.27 v, which the
    limit cuts off again. The echo stops it once the ramp passes the limit by more than a
    cycle of ramp."""
    wire = Wire(profile(), Faults(setpoint_limit_m_s=0.4))
    wire.run()
    reason = wire.driver.outcome.reason
    assert reason.startswith("the drive applies +0.4000 m/s of the +0.4"), reason
    assert "its own speed limit or another scaling" in reason
    setpoints = [s for _, s in wire.commands()]
    assert max(setpoints) < 0.45  # stopped on the ramp, 3 samples past the limit
    below = Wire(profile(), Faults(setpoint_limit_m_s=0.6))  # a limit the run never meets
    below.run()
    assert below.driver.outcome.status == "ok"


def test_a_drive_that_runs_at_three_times_its_set_point_is_not_identified() -> None:
    """A velocity scaling wrong by 3 (K = 3): the run was identified, and the campaign would
    have gone on to ask three times each higher speed. Now it ramps down once the drive runs
    at more than twice its set-point; one with K = 1.5 (a gain, not an error the rig can
    tell) runs as always."""
    wire = Wire(profile(), Faults(setpoint_gain=3.0))
    wire.run()
    d = wire.driver
    assert d.outcome.status == "aborted"
    assert d.outcome.reason.startswith("overspeed: the drive runs at +")
    assert d.motion.rest_confirmed and wire.commands()[-1] == (False, 0.0)
    # Stopped at the third sample beyond 2 x 0.5 + 0.01 m/s: python-control's response of
    # 3 / (0.01 s^2 + 0.2 s + 1) to the ramp passes it 87 cycles into it (0.435 s); the
    # sample of a cycle reaches the driver in the next.
    t = np.arange(200) * CYCLE_S
    y = control.forced_response(control.tf([3.0], list(A[::-1])), t,
                                0.5 * np.clip(t / 0.35, 0.0, 1.0)).outputs  # fmt: skip
    crossing = int(np.argmax(y > 2 * 0.5 + 2 * 0.005))
    assert d.abort_cycle - d._ramp_cycle in range(crossing + 2, crossing + 5)
    gain = Wire(profile(), Faults(setpoint_gain=1.5))
    gain.run()
    assert gain.driver.outcome.status == "ok", gain.driver.outcome.reason


def test_another_master_on_the_bus_stops_the_run() -> None:
    wire = Wire(profile())
    foreign = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)  # is_rx True

    def inject(w: Wire) -> list[can.Message]:
        return [foreign] if w.driver.phase is Phase.RAMP_UP and not w.driver.abort_reason else []

    wire.run(hook=inject)
    d = wire.driver
    assert d.outcome.status == "aborted" and "another master on the bus" in d.outcome.reason
    assert d.counters.foreign_master == 1 and d.motion.rest_confirmed


def test_our_own_frames_echoed_back_are_not_another_master() -> None:
    wire = Wire(profile())
    own = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False, is_rx=False)
    wire.run(hook=lambda w: [own])
    assert wire.driver.outcome.status == "ok" and wire.driver.counters.foreign_master == 0


def test_the_travel_budget_ends_the_hold_before_the_end_stop() -> None:
    v, decel = 0.5, 2.0
    travel = 0.6  # the least run needs 0.5 (0.175 + 0.5) + 0.0625 = 0.4 m
    wire = Wire(profile(travel_m=travel, deceleration_m_s2=decel),
                settle=InlineCheck(settled_after(10.0)))  # fmt: skip
    wire.run()
    d = wire.driver
    assert d.outcome.status == "aborted" and d.outcome.reason.startswith("travel budget")
    # The carriage's true travel (its DC gain is 1) stays inside the budget.
    assert d.motion.commanded_m <= travel
    assert wire.node.plant.state[0] == pytest.approx(0.0, abs=1e-3)
    assert d.motion.measured_m == pytest.approx(d.motion.commanded_m, abs=0.02)
    assert d.motion.rest_confirmed
    assert stop_distance_m(v, decel) == pytest.approx(0.0625)


def test_a_failing_settling_check_stops_the_run_safely() -> None:
    def broken(record) -> bool:
        raise RuntimeError("boom")

    wire = Wire(profile(), settle=InlineCheck(broken))
    wire.run()
    d = wire.driver
    assert d.outcome.status == "aborted"
    assert d.outcome.reason.startswith("the settling check failed: RuntimeError: boom")
    assert d.motion.rest_confirmed and wire.commands()[-1] == (False, 0.0)


def test_the_threaded_check_answers_later_and_hands_over_errors() -> None:
    gate = threading.Event()

    def slow(record: RunRecord) -> bool:
        gate.wait(5)
        if len(record) == 1:
            raise ValueError("bad record")
        return True

    check = ThreadedCheck(slow)
    try:
        three = RunRecord(np.zeros(3), np.zeros(3), np.zeros(3))
        check.submit(three)
        assert check.busy and check.verdict() is None
        with pytest.raises(RuntimeError, match="already running"):
            check.submit(three)
        gate.set()
        deadline = time.monotonic() + 5
        while check.busy and time.monotonic() < deadline:
            time.sleep(0.001)
        assert check.verdict() is True and check.verdict() is None  # handed over once
        check.submit(RunRecord(np.zeros(1), np.zeros(1), np.zeros(1)))
        while check.busy and time.monotonic() < deadline:
            time.sleep(0.001)
        with pytest.raises(ValueError, match="bad record"):
            check.verdict()
    finally:
        check.close()


def test_a_threaded_check_gives_the_same_run_a_little_later() -> None:
    """The verdict comes from another thread some cycles later; the run is the same."""
    wire = Wire(profile(), settle=ThreadedCheck(settled_after(1.0)))
    wire.run(hook=lambda w: time.sleep(0.0002) or [])
    assert wire.driver.outcome.status == "ok" and wire.driver.motion.rest_confirmed
    assert wire.driver.record().t_s[-1] >= 1.0


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"setpoint_m_s": -0.5}, "line speeds must be positive"),
        ({"setpoint_m_s": 0.0}, "line speeds must be positive"),
        ({"setpoint_m_s": 5e-4}, "below 0.001 m/s"),
        ({"travel_m": 0.3}, "needs at least 0.4 m of travel"),
        ({"overspeed_ratio": 0.5}, r"campaign.overspeed_ratio = 0.5: a drive at its set-point"),
        ({"underspeed_ratio": 0.9}, r"campaign.underspeed_ratio = 0.9: .* give 0 \(off\)"),
    ],
)
def test_profiles_refused_before_any_frame(kw: dict, message: str) -> None:
    with pytest.raises(ProfileError, match=message):
        profile(**kw).check(max_setpoint_m_s=1.6, max_slope_m_s2=20.0, resolution_m_s=1e-4)


def test_least_travel_is_the_command_integral() -> None:
    p = profile(travel_m=math.inf)
    assert p.least_travel_m == pytest.approx(0.5 * (0.175 + 0.5) + 0.5**2 / 4)


def test_guarded_signals_become_requests_and_the_handlers_come_back() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with signals.guarded():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)
        assert signals.requested() == signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is before
    assert signals.exit_code(signal.SIGTERM) == 143


def test_signals_after_a_stop_carried_out_do_not_cut_the_summary_short() -> None:
    """Under the CLI: outside a guarded block a signal raises, again and again (a start-up
    that hangs stays interruptible); once a guarded block has ended on a request, the drive
    is at rest and the CLI is saying so: later signals (an impatient operator, a
    supervisor's retries) raise nothing there. Seen as a traceback in the fault matrix's
    row of repeated SIGTERMs, once in a few runs under load."""
    with signals.installed():
        for _ in range(2):
            with pytest.raises(signals.Interrupted):
                signals._handler(signal.SIGTERM, sys._getframe())
    with signals.installed():
        with signals.guarded():
            signals._handler(signal.SIGTERM, sys._getframe())
        signals._handler(signal.SIGTERM, sys._getframe())  # nothing raised
        assert signals.requested() == signal.SIGTERM
    with signals.installed():  # a new CLI run starts afresh
        with signals.guarded():
            pass
        with pytest.raises(signals.Interrupted):
            signals._handler(signal.SIGINT, sys._getframe())


def test_a_stop_signal_inside_a_finalizer_is_kept_not_raised() -> None:
    """A signal raised as ``Interrupted`` inside a ``__del__`` (a bus the collector closes)
    would only be printed, a traceback on the CLI's stderr: it is recorded instead. Anywhere
    else outside a guarded block it still raises."""
    outcomes: list[str] = []

    class Finalized:
        def __del__(self) -> None:
            try:
                self.close()
            except signals.Interrupted:
                outcomes.append("raised")
            else:
                outcomes.append("kept")

        def close(self) -> None:  # the handler runs wherever the signal lands: deeper down
            signals._handler(signal.SIGTERM, sys._getframe())

    with signals.installed():
        Finalized()  # collected at once
        assert outcomes == ["kept"]
        assert signals.requested() == signal.SIGTERM
        with pytest.raises(signals.Interrupted):
            signals._handler(signal.SIGTERM, sys._getframe())


def test_a_signal_swallowed_at_start_up_stops_before_the_guarded_block(monkeypatch) -> None:
    """A C extension that imports a module from its own init clears an ``Interrupted``
    raised there, and the module is left half made: the request is kept, and the first
    guarded block (the campaign's, before it opens a bus) raises it instead of running."""
    with signals.installed():
        with contextlib.suppress(signals.Interrupted):  # swallowed, as such an import does
            signals._handler(signal.SIGTERM, sys._getframe())
        assert signals.unheeded_at_start() == signal.SIGTERM
        entered = []
        with pytest.raises(signals.Interrupted) as stop, signals.guarded():
            entered.append(True)
        assert entered == [] and stop.value.signum == signal.SIGTERM
    with signals.guarded():  # a campaign from Python, without the CLI, starts afresh
        assert signals.requested() is None


def test_a_stop_signal_inside_a_weakref_callback_is_kept_and_silent(monkeypatch) -> None:
    """Where Python cannot raise (a weakref callback, as the import system's module-lock
    clean-up that a Ctrl-C during start-up can land in), ``Interrupted`` went to Python's
    hook for such errors, which prints it with its traceback: kept silently now, its request
    kept. Any other still goes to the hook that was there, and after the block all do."""
    import weakref

    seen: list[type[BaseException]] = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: seen.append(type(u.exc_value)))

    class Target:
        pass

    def interrupted(_: object) -> None:
        signals._handler(signal.SIGINT, sys._getframe())

    def broken(_: object) -> None:
        raise ValueError("a real bug in a callback")

    with signals.installed():
        target = Target()
        ref = weakref.ref(target, interrupted)
        del target  # the callback raises Interrupted where nothing can catch it
        assert signals.requested() == signal.SIGINT
        assert seen == []
        other = Target()
        ref = weakref.ref(other, broken)
        del other
        assert seen == [ValueError]
    target = Target()
    ref = weakref.ref(target, lambda _: (_ for _ in ()).throw(signals.Interrupted(2)))
    del target, ref
    assert seen == [ValueError, signals.Interrupted]  # the hook put back as it was


# -- whatever the drive says: the command stays within the profile and ends disabled -------


class _Scripted(DriveNode):
    """A drive whose every answer is the test's: the velocity it reports each cycle (None:
    no frame that cycle), the last value held once the script runs out; and, from
    ``disabled_from`` answers on, a status that says it is not enabled."""

    script: ClassVar[list[float | None]] = []
    disabled_from: ClassVar[int | None] = None

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._answers = 0
        self._reported = 0.0

    def measured_m_s(self) -> float:
        return self._reported

    def _feedback(self, u: float) -> can.Message | None:
        script = self.script or [0.0]
        v = script[min(self._answers, len(script) - 1)]
        self._answers += 1
        if v is None:
            return None
        self._reported = v
        off = self.disabled_from is not None and self._answers > self.disabled_from
        shown, self.enabled = self.enabled, self.enabled and not off
        try:
            return super()._feedback(u)
        finally:
            self.enabled = shown


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    at_rest=st.integers(0, 120),
    script=st.lists(
        st.one_of(st.none(), st.floats(-2.0, 2.0), st.sampled_from([0.0, 0.001, -0.001])),
        min_size=1,
        max_size=400,
    ),
    abort_at=st.one_of(st.none(), st.integers(0, 500)),
    behind_m=st.sampled_from([math.inf, 0.05, 0.3]),
    disabled_from=st.one_of(st.none(), st.integers(0, 500)),
    events=st.dictionaries(
        st.integers(0, 500),
        st.sampled_from(["emcy", "emcy reset", "boot-up", "pre-operational", "master"]),
        max_size=4,
    ),
)
def test_whatever_the_drive_reports_the_command_stays_in_the_profile_and_ends_disabled(
    at_rest: int,
    script: list[float | None],
    abort_at: int | None,
    behind_m: float,
    disabled_from: int | None,
    events: dict[int, str],
) -> None:
    """Any stream of reported velocities (wild, missing, against the command, stuck), a
    status that stops saying it is enabled, its emergencies and heartbeats in any state,
    another master, and an outside stop, at any cycle: every run ends, disabled at 0; no
    set-point beyond the target or below 0; no step up steeper than the ramp, none down
    steeper than the deceleration but a cut to 0; after a stop no set-point rises; once
    disabled after being enabled the drive is never enabled again; a disabled command is
    always at 0."""
    prof = profile(travel_m=1.0, travel_behind_m=behind_m, rest_timeout_s=0.5, max_record_s=2.0)
    _Scripted.script = [0.0] * at_rest + script  # mostly past the hold at zero: ramped
    _Scripted.disabled_from = disabled_from
    wire = Wire(prof, node=_Scripted, settle=InlineCheck(settled_after(1.5)))

    def stop(w: Wire) -> list[can.Message]:
        if abort_at is not None and w.driver.cycle == abort_at:
            w.driver.abort("an outside stop")
        event = events.get(w.driver.cycle)
        codec = w.node.codec
        if event == "emcy":
            return [_emergency(w.node, 0x5000)]
        if event == "emcy reset":
            return [_emergency(w.node, 0)]
        if event in ("boot-up", "pre-operational"):
            state = {"boot-up": 0x00, "pre-operational": 0x7F}[event]
            return [codec.encode("heartbeat", {"NmtState": state})]
        if event == "master":
            return [can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)]
        return []

    wire.run(max_cycles=5_000, hook=stop)
    d = wire.driver
    commands = wire.commands()
    q = d.codec.setpoint_resolution_m_s
    up = prof.setpoint_m_s / prof.ramp_time_s * prof.cycle_s + q
    down = prof.deceleration_m_s2 * prof.cycle_s + q
    assert d.done and d.outcome is not None
    if any(enable for enable, _ in commands):
        assert commands[-1] == (False, 0.0), commands[-5:]
        first_off = max(i for i, (enable, _) in enumerate(commands) if enable) + 1
        assert not any(enable for enable, _ in commands[first_off:])
    for (_, before), (enable, after) in itertools.pairwise(commands):
        assert -1e-12 <= after <= prof.setpoint_m_s + q
        assert enable or after == 0.0
        assert after - before <= up, (before, after)
        assert before - after <= down or after == 0.0, (before, after)
    if d.abort_cycle is not None:
        after_stop = [s for _, s in commands[d.abort_cycle + 2 :]]
        assert all(b <= a + 1e-12 for a, b in itertools.pairwise(after_stop)), after_stop[:10]


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    frames=st.dictionaries(
        st.integers(0, 400),
        st.lists(
            st.tuples(
                st.one_of(st.integers(0, 0x7FF), st.sampled_from([0x081, 0x181, 0x701, 0x0])),
                st.booleans(),
                st.binary(max_size=8),
            ),
            min_size=1,
            max_size=3,
        ),
        max_size=20,
    )
)
def test_any_frame_on_the_bus_is_read_without_an_error_and_the_run_still_ends_disabled(
    frames: dict[int, list[tuple[int, bool, bytes]]],
) -> None:
    """Frames of any id, length and content from the bus (noise, another node, a broken
    drive) in any cycle: the driver takes each without raising, and whatever they make it
    do (an emergency, another master, a reboot all stop the run), it ends disabled at 0."""
    wire = Wire(profile(rest_timeout_s=0.5, max_record_s=2.0))

    def inject(w: Wire) -> list[can.Message]:
        return [
            can.Message(arbitration_id=i, is_extended_id=ext, data=data)
            for i, ext, data in frames.get(w.driver.cycle, [])
        ]

    wire.run(max_cycles=5_000, hook=inject)
    commands = wire.commands()
    assert wire.driver.done
    if any(enable for enable, _ in commands):
        assert commands[-1] == (False, 0.0)
