"""The bus as the rig finds it before the first frame: does a cycle fit, is it usable.

Two things python-can does not say, each found out otherwise only by the watchdog or a
failed send mid-campaign: whether one cycle's frames fit in the cycle at the bus's bitrate
(``rig.core.busload``), and, on SocketCAN, the controller's error state as the kernel has
it: an interface gone bus-off takes no frame until it is restarted, and one already
error-passive tells of wiring, termination or a node at another bitrate.
"""

from __future__ import annotations

from dataclasses import dataclass

from ramprig_configs.canbus import BusOpenError, CanLink, resolved, socketcan_link
from rig.app.config import BenchConfig, ConfigError
from rig.app.drivelink import Codec
from rig.core.busload import BusLoad, cycle_load
from rig.errors import RunRefusedError

USABLE_STATES = ("ERROR-ACTIVE",)
"""A controller in any other state has seen errors on the bus before the rig sent a frame."""


@dataclass(frozen=True)
class BusCheck:
    load: BusLoad | None
    """The share of the bus a cycle takes, where the bitrate is known and the wall clock
    sets the cycle (lockstep waits for each answer, however long the wire)."""
    link: CanLink | None
    channel: str | None

    def lines(self) -> list[str]:
        """What the console says of the bus before the first run."""
        out = [] if self.load is None else [f"bus: {self.load.text()}"]
        state = None if self.link is None else self.link.state
        if state is not None and state not in USABLE_STATES:
            out.append(
                f"bus: {self.channel} is {state} before the rig's first frame: the bus has "
                "seen errors already (wiring, termination, a node at another bitrate)"
            )
        return out


def check_bus(bench: BenchConfig, codec: Codec) -> BusCheck:
    """The bus as found; a cycle whose frames do not fit is a config error, a controller
    gone bus-off a refusal, both before any frame."""
    try:
        kwargs = resolved(bench.bus.bus_kwargs())
    except BusOpenError:
        return BusCheck(None, None, None)  # said when the bus is opened
    link = socketcan_link(kwargs)
    channel = kwargs.get("channel")
    if link is not None and link.state == "BUS-OFF":
        raise RunRefusedError(
            f"{channel} is bus-off: its controller left the bus after too many errors and "
            "takes no frame; check the wiring, the termination and that every node runs at "
            f"the same bitrate, then restart it (ip link set {channel} type can restart)"
        )
    cfg = bench.campaign
    bitrate = int(kwargs["bitrate"]) if kwargs.get("bitrate") else None
    if bitrate is None and link is not None:
        bitrate = link.bitrate
    load = None
    if cfg.clock != "lockstep" and bitrate is not None:
        load = cycle_load(codec.cycle_payload_bytes, cfg.cycle_s, bitrate,
                          codec.heartbeat_period_s)  # fmt: skip
        if load.share > 1.0:
            raise ConfigError(
                f"campaign.cycle_s: {load.text()}: they need {load.wire_s * 1e3:.2g} ms of "
                "each cycle; lengthen the cycle or raise the bus's bitrate"
            )
    return BusCheck(load, link, None if channel is None else str(channel))
