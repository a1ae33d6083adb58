"""What the rig knows of the drive's protocol, loaded once per campaign: the DBC contract or
the CANopen device (EDS and mapping), and the codec each run starts from."""

from __future__ import annotations

from dataclasses import dataclass

from ramprig_configs.contract import Contract
from ramprig_configs.device import Device, DriveConfig, contract_for, device_for
from rig.app.config import BenchConfig
from rig.core.canopen_codec import CanopenCodec
from rig.core.codec import RigCodec

Codec = RigCodec | CanopenCodec


@dataclass(frozen=True)
class DriveLink:
    drive: DriveConfig
    node_id: int
    contract: Contract
    """The DBC (the only contract of the ``dbc`` protocol; the log's frame names else)."""
    device: Device | None = None
    """The CANopen device, for ``protocol = "canopen"``."""

    @classmethod
    def load(cls, bench: BenchConfig) -> DriveLink:
        drive = bench.drive
        device = device_for(drive, bench.source.parent) if drive.protocol == "canopen" else None
        contract = contract_for(drive, bench.source.parent) if device is None else Contract.load()
        return cls(drive, bench.campaign.node_id, contract, device)

    @property
    def canopen(self) -> bool:
        return self.device is not None

    def codec(self) -> Codec:
        """A fresh codec; a CANopen run replaces it with the one its configuration read."""
        if self.device is not None:
            return CanopenCodec(self.device, self.node_id)
        return RigCodec(node_id=self.node_id, contract=self.contract)
