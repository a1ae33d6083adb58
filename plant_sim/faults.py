"""Seeded fault injection on the frames the drive sends.

Drops, delays (which also reorder), duplicates, corrupted CRCs and stale alive counters act
on the feedback frames; "stop answering" silences everything from a time on; "reboot" is
scheduled for the node to carry out. The stream of random draws depends only on the seed and
the run number, so a failing fault test reproduces exactly.
"""

from __future__ import annotations

from typing import Any

import can
import numpy as np

from plant_sim.config import Faults
from ramprig_configs.e2e import apply_profile2_crc


class FaultInjector:
    """``contract``: the DBC of an E2E-protected feedback frame (stale counters need it);
    feedback without an alive counter (CANopen PDOs, a DBC without one) gets none."""

    def __init__(
        self,
        config: Faults,
        seed: int,
        feedback_id: int,
        contract: Any | None = None,
        feedback_length: int = 8,
    ) -> None:
        self.config = config
        self._seed = seed
        self._feedback_id = feedback_id
        self._feedback_length = feedback_length
        self._contract = contract
        self.reset(0)

    def reset(self, run: int) -> None:
        self._rng = np.random.default_rng([self._seed, run, 0xFA])
        self._held: list[tuple[float, can.Message]] = []
        self._rebooted = False
        self._emergency_sent = False
        self._enable_lost = False
        self._last_counter: int | None = None
        self.injected: dict[str, int] = {}

    def silent(self, clock_s: float) -> bool:
        stop = self.config.stop_after_s
        return stop is not None and clock_s >= stop

    def reboot_due(self, clock_s: float) -> bool:
        at = self.config.reboot_at_s
        if at is None or self._rebooted or clock_s < at:
            return False
        self._rebooted = True
        self.count("reboot")
        return True

    def emergency_due(self, clock_s: float) -> bool:
        at = self.config.emergency_at_s
        if at is None or self._emergency_sent or clock_s < at:
            return False
        self._emergency_sent = True
        self.count("emergency")
        return True

    @property
    def enable_chain_opened(self) -> bool:
        """The enable chain has opened in this run (``enable_chain_open`` said so)."""
        return self._enable_lost

    def enable_chain_open(self, clock_s: float) -> bool:
        """Whether the drive's enable chain is open by now (it stays open for the run)."""
        at = self.config.enable_lost_at_s
        if at is None or clock_s < at:
            return False
        if not self._enable_lost:
            self._enable_lost = True
            self.count("enable_lost")
        return True

    def boot_emergency(self) -> int | None:
        """The EMCY code the drive reports as it boots, if it has one (counted)."""
        code = self.config.boot_emergency_code
        if code is not None:
            self.count("boot_emergency")
        return code

    def foreign(self) -> list[can.Message]:
        """One cycle's worth of another node's frames: unknown standard ids, extended ids
        (some with the drive's own id bits), and the drive's feedback id with a wrong length
        (with the right one, a frame of a protocol without a CRC would pass for the drive's:
        keeping COB-IDs unique is the network's design, not the rig's)."""
        out = []
        for _ in range(self.config.foreign_frames_per_cycle):
            kind = int(self._rng.integers(3))
            length = int(self._rng.integers(0, 9))
            data = bytes(self._rng.integers(0, 256, length, dtype=np.uint8))
            if kind == 0:
                fid, ext = int(self._rng.integers(0x300, 0x600)), False
            elif kind == 1:
                fid, ext = self._feedback_id | int(self._rng.integers(1, 0x1000)) << 11, True
            else:
                fid, ext = self._feedback_id, False
                data = data[:-1] if len(data) == self._feedback_length else data
            out.append(can.Message(arbitration_id=fid, is_extended_id=ext, data=data))
        self.count("foreign", len(out))
        return out

    def filter(self, frames: list[can.Message], clock_s: float) -> list[can.Message]:
        """The frames that leave the drive now, in the order they leave."""
        if self.silent(clock_s):
            self._held.clear()
            return []
        if not self.config.any:
            return frames
        due = [f for t, f in self._held if t <= clock_s]
        self._held = [(t, f) for t, f in self._held if t > clock_s]
        out = due
        cfg = self.config
        for frame in frames:
            if frame.arbitration_id != self._feedback_id:
                out.append(frame)
                continue
            if self._contract is not None:
                counter = self._raw(frame)["AliveCounter"]
                if self._draw(cfg.stale_counter_probability) and self._last_counter is not None:
                    frame = self._with_counter(frame, self._last_counter)
                    self.count("stale_counter")
                self._last_counter = counter
            if self._draw(cfg.corrupt_crc_probability):
                data = bytearray(frame.data)
                data[0] ^= 0xA5
                frame = _copy(frame, bytes(data))
                self.count("corrupt_crc")
            if self._draw(cfg.drop_probability):
                self.count("drop")
                continue
            if cfg.delay_s > 0 and self._draw(cfg.delay_probability):
                self._held.append((clock_s + cfg.delay_s, frame))
                self.count("delay")
                continue
            out.append(frame)
            out += self.foreign()
            if self._draw(cfg.duplicate_probability):
                out.append(_copy(frame, bytes(frame.data)))
                self.count("duplicate")
        return out

    def _draw(self, probability: float) -> bool:
        return probability > 0 and float(self._rng.random()) < probability

    def count(self, what: str, n: int = 1) -> None:
        """One more injected fault of this kind (the node counts the ones it carries out)."""
        if n:
            self.injected[what] = self.injected.get(what, 0) + n

    def _raw(self, frame: can.Message) -> dict[str, int]:
        return self._contract.decode("feedback", bytes(frame.data), scaling=False)

    def _with_counter(self, frame: can.Message, counter: int) -> can.Message:
        """The frame again with an old counter, its CRC made right: only the receiver's
        counter check can tell."""
        msg = self._contract.message("feedback")
        raw = msg.decode(bytes(frame.data), decode_choices=False, scaling=False)
        names = {"AliveCounter": counter, "CRC": 0}
        for key, value in names.items():
            raw[self._contract.field("feedback", key).name] = value
        data = msg.encode(raw, scaling=False)
        data_id = self._contract.data_id("feedback")
        return _copy(frame, (apply_profile2_crc(data, data_id)))


def _copy(frame: can.Message, data: bytes) -> can.Message:
    return can.Message(
        arbitration_id=frame.arbitration_id,
        is_extended_id=frame.is_extended_id,
        data=data,
        timestamp=frame.timestamp,
    )
