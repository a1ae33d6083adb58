"""How much of the bus one cycle's frames take: a cycle that does not fit the bitrate.

On a real bus every cycle's frames (SYNC, the command, the drive's answer, and the drive's
heartbeat now and then) must go over the wire within the cycle, or each is later than the
last until the watchdog aborts the run for no reason the user can see. The length of a
classic CAN frame in the worst case, bit stuffing included, is Davis, Burns, Bril and
Lukkien's (Real-Time Systems 35, 2007, eq. 1): ``g + 8 s + 13 + floor((g + 8 s - 1) / 4)``
bits for ``s`` data bytes, ``g`` = 34 for an 11-bit identifier and 54 for a 29-bit one (of
its 47 or 67 bits of frame, the 13 after the CRC, with the interframe space, are not
stuffed). No I/O here: the campaign checks a config with it before any frame.
"""

from __future__ import annotations

from dataclasses import dataclass


def frame_bits(data_bytes: int, extended: bool = False) -> int:
    """The worst-case length of one classic CAN data frame, interframe space included."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"a classic CAN frame carries 0 to 8 data bytes, not {data_bytes}")
    g = 54 if extended else 34
    return g + 8 * data_bytes + 13 + (g + 8 * data_bytes - 1) // 4


@dataclass(frozen=True)
class BusLoad:
    """The share of the bus a cycle's frames take, in the worst case."""

    bits_per_cycle: float
    bitrate: int
    cycle_s: float

    @property
    def share(self) -> float:
        return self.bits_per_cycle / (self.bitrate * self.cycle_s)

    @property
    def wire_s(self) -> float:
        """How long the cycle's frames hold the bus."""
        return self.bits_per_cycle / self.bitrate

    def text(self) -> str:
        return (
            f"at {self.bitrate / 1000:g} kbit/s a {self.cycle_s * 1e3:g} ms cycle's frames "
            f"take {100 * self.share:.0f} % of the bus (worst case, bit stuffing included)"
        )


def cycle_load(
    payload_bytes: tuple[int, ...],
    cycle_s: float,
    bitrate: int,
    heartbeat_period_s: float | None = None,
) -> BusLoad:
    """The frames of one cycle (their data bytes), and a one-byte heartbeat every
    ``heartbeat_period_s``, spread over the cycles it spans."""
    bits = float(sum(frame_bits(n) for n in payload_bytes))
    if heartbeat_period_s:
        bits += frame_bits(1) * cycle_s / heartbeat_period_s
    return BusLoad(bits, bitrate, cycle_s)
