"""The drive's CAN node with no I/O: frames and time in, frames to send out.

``on_frame(frame, now_s)`` takes one received frame, ``poll(now_s)`` lets time pass (free
mode cycles, heartbeats, delayed frames, scheduled faults); both return the frames to send.
A loop that owns a bus (``plant_sim.runner``) or a test wires them up.

Clock: in ``sync`` mode the drive's time is its cycle count times the cycle time, so a
lockstep run is deterministic whatever the wall clock does; in ``free`` mode it is ``now_s``.

Safety: Enable low -> setpoint zero (the amplifier drives the valve to zero); no valid
command for ``command_timeout_cycles`` -> safe state (setpoint zero, Fault set, one EMCY
CommandTimeout); the fault clears on a valid command with Enable low (EMCY NoError).
Frames with a bad CRC, a stale or jumping counter or a wrong length are rejected, counted
and never refresh the timeout.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from enum import IntEnum

import can

from plant_sim.config import Node
from plant_sim.faults import FaultInjector
from plant_sim.plant import Plant
from plant_sim.protocol import Codec, CounterCheck, FrameError
from ramprig_configs.device import feedback_sampling

EMCY_NO_ERROR = 0x0000
EMCY_COMMAND_TIMEOUT = 0x8130
"""CiA 301 error codes, also in the DBC's value table (ErrorCode)."""
ERROR_REGISTER_COMMUNICATION = 0x10


class NmtState(IntEnum):
    """CiA 301 NMT states; their numbers on the bus come from the DBC (NmtState)."""

    BOOT_UP = 0
    STOPPED = 4
    OPERATIONAL = 5
    PRE_OPERATIONAL = 127


@dataclass
class NodeStatus:
    """What the live status line and the tests read."""

    cycles: int = 0
    feedback_sent: int = 0
    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    """By reason: crc, counter, dlc; foreign frames are counted under 'foreign'."""
    timeouts: int = 0
    reboots: int = 0


_NMT_NAMES = {
    NmtState.BOOT_UP: "BootUp",
    NmtState.STOPPED: "Stopped",
    NmtState.OPERATIONAL: "Operational",
    NmtState.PRE_OPERATIONAL: "PreOperational",
}
"""The names of the DBC's NmtState value table."""


class DriveNode:
    protocol = "dbc"
    """Whose default sampling rule the drive follows (``feedback_sampling``)."""

    def __init__(self, plant: Plant, codec: Codec | None = None, node: Node | None = None) -> None:
        self.plant = plant
        self.config = node or plant.config.node
        self.feedback_sampled = feedback_sampling(self.protocol, self.config.feedback_sampled)
        self._sampled_first = self.config.mode == "free" or self.feedback_sampled == "at_sync"
        """The feedback measured before the cycle's physics: on its own period (what a
        master timing it by the bus sees) and at SYNC (a CiA 301 synchronous TPDO)."""
        self.status = NodeStatus()
        self._pending: list[can.Message] = []
        self._t0_s = 0.0
        self.run = 0
        self._started = False
        self._setup_protocol(codec)
        self._faults = self._fault_injector()
        self._frozen_m_s: float | None = None
        """What a frozen velocity feedback reads (``frozen_feedback_at_s``)."""
        cylinder = getattr(plant.config, "cylinder", None)
        switch = None if cylinder is None else cylinder.overtravel_switch_m
        self._overtravel_m = None if switch is None else cylinder.stroke_m / 2 - switch
        """How far from mid-stroke an overtravel switch opens the enable chain, if any."""
        self._boot(0.0)

    def _setup_protocol(self, codec: Codec | None) -> None:
        """The frames' side: here ramprig's DBC (``Codec``); a CANopen node overrides it."""
        self.codec = codec or Codec(node_id=self.config.node_id)
        if self.codec.node_id != self.config.node_id:
            raise ValueError(
                f"codec is for node {self.codec.node_id}, the node config says "
                f"{self.config.node_id}"
            )
        contract = self.codec.contract
        self._sync_id = self.codec.frame_id("sync")
        self._reset_command = contract.value("nmt", "Command", "ResetNode", 0x81)
        self._nmt_wire = {
            state: contract.value("heartbeat", "NmtState", name, int(state))
            for state, name in _NMT_NAMES.items()
        }
        self._velocity = contract.field("feedback", "MeasuredVelocity")
        has = contract.has
        self._echo = (
            contract.field("feedback", "SetpointEcho") if has("feedback", "SetpointEcho") else None
        )
        self._cycle_modulo = (
            contract.field("feedback", "Cycle").modulo if has("feedback", "Cycle") else 1
        )
        self._detail = (
            contract.field("emergency", "FaultDetail") if has("emergency", "FaultDetail") else None
        )

    def _command_check(self) -> CounterCheck | None:
        return self.codec.counter_check("command")

    def _fault_injector(self) -> FaultInjector:
        c = self.codec
        return FaultInjector(
            self.plant.config.faults,
            self.plant.config.seed,
            c.frame_id("feedback"),
            c.contract if c.contract.protected("feedback") else None,
            feedback_length=c.message("feedback").length,
        )

    # -- state --------------------------------------------------------------------------

    def _boot(self, now_s: float) -> None:
        self.nmt = NmtState.BOOT_UP
        self.enabled = False
        self.fault = False
        self._fault_held = False
        """A fault that Enable low does not clear (``Faults.boot_emergency_code``)."""
        self._enable_seen_low = False
        self.setpoint_m_s = 0.0
        self._command_cycle = 0
        self._counter_check = self._command_check()
        self._cycles_since_command = 0
        self._boot_done_s = now_s + self.config.boot_time_s
        self._last_sync_s: float | None = None
        self._synced = False
        """A SYNC came since the boot: the command timeout's safe state is for a drive that
        was commanded."""
        self._next_heartbeat_s = now_s
        self._next_cycle_s = now_s

    def start(self, now_s: float = 0.0, run: int = 0) -> list[can.Message]:
        """Power on: the plant at rest, the boot-up heartbeat sent."""
        self.run = run
        self.plant.reset(run)
        self._faults.reset(run)
        self._t0_s = now_s if self.config.mode == "free" else 0.0
        self._boot(self._clock(now_s))
        self._started = True
        return self.poll(now_s)

    def _reset_node(self, now_s: float) -> None:
        """NMT reset node: the drive restarts as at power-on, with the next run's seed and oil
        temperature (what ``start`` gives run ``k``), and boots again."""
        self.run += 1
        self.plant.reset(self.run)
        self._faults.reset(self.run)
        self._t0_s = now_s if self.config.mode == "free" else 0.0
        self._boot(self._clock(now_s))

    @property
    def injected(self) -> dict[str, int]:
        """Faults injected so far, by kind."""
        return self._faults.injected

    def _clock(self, now_s: float) -> float:
        return self.plant.time_s if self.config.mode == "sync" else now_s - self._t0_s

    # -- inputs -------------------------------------------------------------------------

    def on_frame(self, frame: can.Message, now_s: float) -> list[can.Message]:
        if not self._started:
            raise RuntimeError("call start() before feeding frames")
        answer: list[can.Message] = []
        if frame.arbitration_id == self._sync_id and not frame.is_extended_id:
            if self.config.mode == "sync":
                self._last_sync_s = now_s
                self._synced = True
                answer = self._cycle()
        else:
            self._on_command(frame, now_s)
        # The SYNC's feedback goes out last: a master that takes it as the cycle's answer
        # has then heard all else the drive said at that SYNC (its heartbeat, an EMCY),
        # however the frames are spread in time on a real bus.
        return self._faults.filter(self._due(now_s) + answer, self._clock(now_s))

    def _on_command(self, frame: can.Message, now_s: float) -> None:
        try:
            name, signals = self.codec.decode(frame)
        except FrameError as exc:
            self.status.rejected[exc.reason] += 1
            return
        if name == "nmt":
            if int(signals["NodeId"]) in (0, self.config.node_id) and (
                int(signals["Command"]) == self._reset_command
            ):
                self._reset_node(now_s)
            return
        if name != "command":
            return  # our own frames echoed, or another node's traffic of the same protocol
        try:
            if self._counter_check is not None:
                self._counter_check.accept(int(signals["AliveCounter"]))
        except FrameError as exc:
            self.status.rejected[exc.reason] += 1
            return
        if self.nmt is not NmtState.OPERATIONAL:
            return
        self._accept(bool(signals["Enable"]), float(signals["VelocitySetpoint"]),
                     int(signals.get("Cycle", 0)))  # fmt: skip

    def _accept(self, enable: bool, setpoint_m_s: float, cycle: int = 0) -> None:
        """A valid command in the operational state: the one rule of enable and fault."""
        self.status.accepted += 1
        self._cycles_since_command = 0
        self._command_cycle = cycle
        if not enable:
            self._enable_seen_low = True
            if self.fault and not self._fault_held:
                self.fault = False
                self._pending.append(self._emcy(EMCY_NO_ERROR, 0))
        self.enabled = (
            enable and self._enable_seen_low and not self.fault
            and not self._faults.enable_chain_opened and not self._past_overtravel()
        )  # fmt: skip
        limit = self._faults.config.setpoint_limit_m_s
        if limit is not None:
            setpoint_m_s = min(max(setpoint_m_s, -limit), limit)
        self.setpoint_m_s = setpoint_m_s if self.enabled else 0.0

    # -- time -----------------------------------------------------------------------------

    def poll(self, now_s: float) -> list[can.Message]:
        return self._faults.filter(self._due(now_s), self._clock(now_s))

    def _due(self, now_s: float) -> list[can.Message]:
        """Frames that time makes due: pending EMCYs, heartbeats, free-mode cycles."""
        out: list[can.Message] = list(self._pending)
        self._pending.clear()
        clock = self._clock(now_s)
        if self._faults.reboot_due(clock):
            self.status.reboots += 1
            self._boot(clock)
        if self._faults.emergency_due(clock) and self.nmt is NmtState.OPERATIONAL:
            self.fault = True
            self.enabled = False
            self._enable_seen_low = False
            self.setpoint_m_s = 0.0
            out.append(self._emcy(self._faults.config.emergency_code, 0))
        if self.enabled and self._faults.enable_chain_open(clock):
            self.enabled = False
            self.setpoint_m_s = 0.0
        if self.config.mode == "sync":
            out += self._without_sync(now_s)
        out += self._nmt_due(clock)
        if self.config.mode == "free":
            behind = 0
            while clock >= self._next_cycle_s and behind < 10:
                out += self._cycle()
                self._next_cycle_s += self.config.cycle_s
                behind += 1
            if clock >= self._next_cycle_s:  # too far behind: skip, do not race to catch up
                self._next_cycle_s = clock + self.config.cycle_s
        return out

    def _nmt_due(self, clock: float) -> list[can.Message]:
        """Boot-up, the drive's own start once booted, and the heartbeat."""
        out: list[can.Message] = []
        if self.nmt is NmtState.BOOT_UP:
            out.append(self._heartbeat(clock))
            self.nmt = NmtState.PRE_OPERATIONAL
            out += self._boot_emergency()
        if self.nmt is NmtState.PRE_OPERATIONAL and clock >= self._boot_done_s:
            self.nmt = NmtState.OPERATIONAL
        if clock >= self._next_heartbeat_s:
            out.append(self._heartbeat(clock))
        return out

    def _boot_emergency(self) -> list[can.Message]:
        """Right after boot-up: the EMCY of a fault the drive boots with, held."""
        code = self._faults.boot_emergency()
        if code is None:
            return []
        self.fault = self._fault_held = True
        return [self._emcy(code, 0)]

    def _past_overtravel(self) -> bool:
        """The carriage is past an overtravel switch: the enable chain is open while it is
        (an unpowered valve does not bring it back)."""
        limit = self._overtravel_m
        return limit is not None and abs(self.plant.position_m) > limit

    def _without_sync(self, now_s: float) -> list[can.Message]:
        """SYNC lost (the rig died, the bus broke): after the command timeout the drive goes
        to its safe state and runs on its own clock to rest, instead of holding the last
        setpoint for ever."""
        timeout = self.config.sync_timeout_s
        if self._last_sync_s is None:
            # No SYNC since the boot. An axis a reboot caught moving goes on moving, on the
            # drive's own clock from here, its valve unpowered; one at rest waits as it is.
            if abs(self.plant.velocity_m_s) > 1e-6:
                self._last_sync_s = now_s
            return []
        if now_s - self._last_sync_s <= timeout:
            return []
        out: list[can.Message] = []
        if self._synced and not self.fault and self.nmt is NmtState.OPERATIONAL:
            self._enter_safe_state()
            out, self._pending[:] = list(self._pending), []
        while now_s - self._last_sync_s > timeout + self.config.cycle_s:
            self.plant.advance(0.0, 0.0, self.config.cycle_s)
            self._last_sync_s += self.config.cycle_s
        return out

    def _cycle(self) -> list[can.Message]:
        """One physics cycle with the command held, and the feedback frame.

        At SYNC (``sync``) the frame carries the velocity at the SYNC (``at_sync``, CiA
        301's synchronous TPDO), or at the end of the cycle the SYNC starts
        (``after_cycle``): the rig's ``[drive] feedback_sampled`` says which its record
        reads. On its own period (``free``) the drive samples first and then applies the
        command over its cycle: the frame leaves at the sampling time, and a master that
        times feedback by the bus (it cannot know the drive's cycle) sees the velocity of
        that moment, as from a real drive. Sampled after the cycle, it came one cycle early,
        and the rig's models were a cycle short of the drive's lag (3 ms on the DBC at
        30 m/min)."""
        if self.nmt is NmtState.OPERATIONAL:
            self._cycles_since_command += 1
            if self._cycles_since_command > self.config.command_timeout_cycles and not self.fault:
                self._enter_safe_state()
        u = self.setpoint_m_s
        frames = self._sample(u) if self._sampled_first else []
        faults = self._faults.config
        applied = (-u if faults.reversed_command else u) * faults.setpoint_gain
        applied += self._valve_offset_m_s()
        lost_at_s = faults.pump_lost_at_s
        if lost_at_s is not None and self.plant.time_s >= lost_at_s:
            applied = 0.0  # no flow, whatever the valve is told: the set-point echo is u
        self.plant.advance(applied, applied, self.config.cycle_s)
        if self.enabled and self._past_overtravel():  # the axis moves only here
            self.enabled = False
            self.setpoint_m_s = 0.0
        self.status.cycles += 1
        return frames if self._sampled_first else self._sample(u)

    def _valve_offset_m_s(self) -> float:
        """An uncompensated valve null offset, in m/s of the set-point it amounts to: the
        hydraulics add it while the valve is powered (enabled); the set-point the drive
        applied, and echoes, has none of it."""
        return self._faults.config.creep_m_s if self.enabled else 0.0

    def _sample(self, u: float) -> list[can.Message]:
        """The feedback frame now, unless a fault keeps the drive silent."""
        if self._faults.silent(self.plant.time_s):
            return []
        frame = self._feedback(u)
        if frame is None:
            return []
        self.status.feedback_sent += 1
        return [frame]

    def _feedback(self, u: float) -> can.Message | None:
        """The cycle's feedback frame, with the setpoint ``u`` the drive applied."""
        return self.codec.encode(
            "feedback",
            {
                "Enabled": int(self.enabled),
                "Saturated": int(self.plant.saturation.any),
                "Fault": int(self.fault),
                "CommandValid": int(self._cycles_since_command <= 1),
                "MeasuredVelocity": self._velocity.quantise(
                    self._velocity.clamp(self.measured_m_s())
                ),
                "SetpointEcho": self._echo.quantise(self._echo.clamp(u)) if self._echo else 0.0,
                "Cycle": self._command_cycle % self._cycle_modulo,
            },
            strict=False,  # every value is clamped or masked to its signal's range above
        )

    def measured_m_s(self) -> float:
        """The velocity the drive reports: its sensor's, with the sign it is wired with."""
        v = self.plant.measure()
        faults = self._faults.config
        if faults.dead_feedback:
            return 0.0
        frozen_at_s = faults.frozen_feedback_at_s
        if frozen_at_s is not None and self.plant.time_s >= frozen_at_s:
            if self._frozen_m_s is None:
                self._frozen_m_s = v
            v = self._frozen_m_s
        return -v if faults.reversed_feedback else v

    def _enter_safe_state(
        self, code: int = EMCY_COMMAND_TIMEOUT, detail: int | None = None
    ) -> None:
        """A timeout: the fault, reported once (by default the command timeout's EMCY)."""
        if not self.fault:
            self.status.timeouts += 1
            detail = self._cycles_since_command if detail is None else detail
            self._pending.append(self._emcy(code, detail))
        self.fault = True
        self.enabled = False
        self._enable_seen_low = False
        self.setpoint_m_s = 0.0

    def _heartbeat(self, clock: float) -> can.Message:
        # On the period's grid (no drift from rounding), unless far behind.
        self._next_heartbeat_s = max(
            self._next_heartbeat_s + self.config.heartbeat_s, clock + 0.5 * self.config.heartbeat_s
        )
        return self.codec.encode("heartbeat", {"NmtState": self._nmt_wire[self.nmt]})

    def _emcy(self, code: int, detail: int) -> can.Message:
        register = ERROR_REGISTER_COMMUNICATION if code else 0
        return self.codec.encode(
            "emergency",
            {"ErrorCode": code, "ErrorRegister": register,
             "FaultDetail": int(self._detail.clamp(detail)) if self._detail else 0},
        )  # fmt: skip
