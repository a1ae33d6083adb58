"""What an EMCY error code means, so that a run's reason says it in words.

CiA 301's table of emergency error codes: the classes (the high byte) and the communication
codes a drive's CANopen stack itself sends. A profile's or a manufacturer's finer codes fall
back to their class ("Device hardware" for 0x5012). A drive whose protocol names its own
codes (the DBC's value table) is named by those first.
"""

from __future__ import annotations

from collections.abc import Mapping

CIA301: Mapping[int, str] = {
    0x0000: "no error",
    0x1000: "generic error",
    0x2000: "current",
    0x2100: "current, device input side",
    0x2200: "current inside the device",
    0x2300: "current, device output side",
    0x3000: "voltage",
    0x3100: "mains voltage",
    0x3200: "voltage inside the device",
    0x3300: "output voltage",
    0x4000: "temperature",
    0x4100: "ambient temperature",
    0x4200: "device temperature",
    0x5000: "device hardware",
    0x6000: "device software",
    0x6100: "internal software",
    0x6200: "user software",
    0x6300: "data set",
    0x7000: "additional modules",
    0x8000: "monitoring",
    0x8100: "communication",
    0x8110: "CAN overrun, frames lost",
    0x8120: "CAN error passive",
    0x8130: "life guard or heartbeat error",
    0x8140: "recovered from bus off",
    0x8150: "CAN-ID collision",
    0x8200: "protocol error",
    0x8210: "PDO not processed, length error",
    0x8220: "PDO length exceeded",
    0x8230: "DAM MPDO not processed",
    0x8240: "unexpected SYNC data length",
    0x8250: "RPDO timeout",
    0x9000: "external error",
    0xF000: "additional functions",
    0xFF00: "device specific",
}


def emergency_name(code: int, own: Mapping[int, str] | None = None) -> str:
    """The most specific name: the protocol's ``own`` for the exact code, else CiA 301's
    for the code, its group (0xFFF0) or its class (0xFF00, then 0xF000)."""
    if own and code in own:
        return own[code]
    for mask in (0xFFFF, 0xFFF0, 0xFF00, 0xF000):
        name = CIA301.get(code & mask)
        if name is not None:
            return name
    return ""
