"""AUTOSAR E2E profile 2's CRC, by table: the CRC byte the contract's protected frames carry.

CRC-8/AUTOSAR (poly 0x2F, init 0xFF, no reflection, xor-out 0xFF) over the payload after its
CRC byte, then the message's data id; the same bytes as ``cantools.autosar.end_to_end``
(its ``compute_profile2_crc`` with a data id), whose bit-by-bit ``crccheck`` was a fifth of
the lockstep loop's frame handling. Both sides of the link use these (``rig.core.codec``,
``plant_sim``); the tests check them against cantools.
"""

from __future__ import annotations

_POLY = 0x2F


def _table() -> tuple[int, ...]:
    out = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ _POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        out.append(crc)
    return tuple(out)


_TABLE = _table()


def crc8_autosar(data: bytes) -> int:
    crc = 0xFF
    table = _TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


def profile2_crc(payload: bytes, data_id: int) -> int:
    """The CRC of a profile-2 payload (its byte 0 is the CRC's place and not covered)."""
    crc = 0xFF
    table = _TABLE
    for byte in payload[1:]:
        crc = table[crc ^ byte]
    return table[crc ^ (data_id & 0xFF)] ^ 0xFF


def apply_profile2_crc(payload: bytes, data_id: int) -> bytes:
    return bytes((profile2_crc(payload, data_id),)) + bytes(payload[1:])


def check_profile2_crc(payload: bytes, data_id: int) -> bool:
    return len(payload) >= 2 and payload[0] == profile2_crc(payload, data_id)
