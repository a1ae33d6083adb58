"""The compiled PDO fields against the canopen package's own PDO variables, on both bundled
EDS files: the rig's command payloads and what it reads from any payload, and the simulated
drive's feedback payloads."""

from __future__ import annotations

import math
from pathlib import Path

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from plant_sim import Plant
from plant_sim.canopen_node import CanopenDriveNode
from plant_sim.node import NmtState
from ramprig_configs import path
from ramprig_configs.device import DeviceObjects, DriveConfig, PdoField, compiled_fields, device_for
from rig.core.canopen_codec import CanopenCodec

ROOT = Path(__file__).parent.parent
DRIVES = {
    "drive.eds": DriveConfig(protocol="canopen"),
    "drive_alt.eds": DriveConfig(
        protocol="canopen",
        eds=str(ROOT / "configs" / "drive_alt.eds"),
        objects=DeviceObjects(setpoint_m_s=1e-6, actual_velocity_m_s=1e-5),
    ),
}


def codecs(name: str) -> tuple[CanopenCodec, CanopenCodec]:
    """The compiled codec, and one that leaves every access to the library's variables."""
    device = device_for(DRIVES[name], ROOT / "configs")
    compiled, library = CanopenCodec(device), CanopenCodec(device)
    assert compiled._rpdo_fields is not None and compiled._tpdo_fields is not None
    library._rpdo_fields = library._tpdo_fields = None
    return compiled, library


def _same(a: object, b: object) -> bool:
    """Equal, NaN equal to NaN (a PDO carries no set-point echo)."""
    if a is None or b is None or not hasattr(a, "_asdict"):
        return a == b
    da, db = a._asdict(), b._asdict()  # type: ignore[attr-defined]
    return da.keys() == db.keys() and all(
        x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))
        for x, y in zip(da.values(), db.values(), strict=True)
    )


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(sorted(DRIVES)),
    st.lists(st.tuples(st.floats(-40.0, 40.0) | st.just(math.nan), st.booleans()),
             min_size=1, max_size=8),
)  # fmt: skip
def test_commands_are_the_librarys_payloads(name: str, steps: list[tuple[float, bool]]) -> None:
    """Set-points beyond the object's range (clamped) and NaN (0) included, in sequence:
    the objects a command does not set keep what the last one left."""
    compiled, library = codecs(name)
    for cycle, (setpoint, enable) in enumerate(steps):
        ours, theirs = (
            compiled.command(setpoint, enable, cycle),
            library.command(setpoint, enable, cycle),
        )
        assert bytes(ours.data) == bytes(theirs.data)
        assert ours.arbitration_id == theirs.arbitration_id
        assert compiled.decode_command(ours) == library.decode_command(theirs)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(sorted(DRIVES)), st.data())
def test_any_payload_reads_as_the_library_reads_it(name: str, data: st.DataObject) -> None:
    """Every bit pattern, negative velocities and set-points among them."""
    compiled, library = codecs(name)
    tpdo = data.draw(st.binary(min_size=compiled._tpdo_bytes, max_size=compiled._tpdo_bytes))
    rpdo = data.draw(st.binary(min_size=compiled._rpdo_bytes, max_size=compiled._rpdo_bytes))
    feedback = can.Message(arbitration_id=compiled.feedback_id, data=tpdo, is_extended_id=False)
    command = can.Message(arbitration_id=compiled.command_id, data=rpdo, is_extended_id=False)
    assert _same(compiled.decode(feedback), library.decode(feedback))
    assert compiled.decode_command(command) == library.decode_command(command)


def test_an_object_off_byte_boundaries_or_mapped_short_stays_with_the_library() -> None:
    compiled, _ = codecs("drive.eds")
    var = compiled._tpdo[compiled.device.objects.status_word]
    assert PdoField.of(var) is not None
    var.length = 8  # its type has 16
    assert PdoField.of(var) is None
    var.length, var.offset = 16, 4
    assert PdoField.of(var) is None
    velocity = compiled._tpdo[compiled.device.objects.actual_velocity]
    assert compiled_fields(velocity) is not None
    assert compiled_fields(var, velocity) is None  # one that cannot be: the PDO stays whole


def nodes(name: str) -> tuple[CanopenDriveNode, CanopenDriveNode]:
    """The drive with its compiled TPDO, and one that packs it with the library's variables."""
    device = device_for(DRIVES[name], ROOT / "configs")
    made = [CanopenDriveNode(Plant.from_toml(path("plant/flying_saw.toml")), device)
            for _ in range(2)]  # fmt: skip
    assert made[0]._tpdo_fields is not None and made[0]._rpdo_fields is not None
    made[1]._tpdo_fields = made[1]._rpdo_fields = None
    return made[0], made[1]


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(sorted(DRIVES)),
    st.lists(st.tuples(st.floats(-50.0, 50.0) | st.just(math.nan), st.booleans(), st.booleans()),
             min_size=1, max_size=6),
)  # fmt: skip
def test_the_drives_feedback_is_the_librarys_payload(
    name: str, states: list[tuple[float, bool, bool]]
) -> None:
    """Velocities beyond the object's range (clamped) and NaN (0), enabled or not, faulted
    or not, in sequence."""
    compiled, library = nodes(name)
    for velocity, enabled, fault in states:
        for node in (compiled, library):
            node.nmt = NmtState.OPERATIONAL
            node.enabled, node.fault = enabled, fault
            node.plant.measure = lambda v=velocity: v  # type: ignore[method-assign]
        ours, theirs = compiled._feedback(0.0), library._feedback(0.0)
        assert ours is not None and theirs is not None
        assert bytes(ours.data) == bytes(theirs.data)
        assert ours.arbitration_id == theirs.arbitration_id


@settings(max_examples=100, deadline=None)
@given(st.sampled_from(sorted(DRIVES)), st.data())
def test_the_drive_reads_any_command_payload_as_the_library_does(
    name: str, data: st.DataObject
) -> None:
    """Through the library's own RPDO reception (the network hands the map to the node)."""
    compiled, library = nodes(name)
    length = len(compiled._rpdo.data)
    for _ in range(3):
        payload = data.draw(st.binary(min_size=length, max_size=length))
        frame = can.Message(arbitration_id=compiled._rpdo.cob_id, data=payload,
                            is_extended_id=False)  # fmt: skip
        for node in (compiled, library):
            node.nmt = NmtState.OPERATIONAL
            node._on_command(frame, 0.0)
        assert compiled._received is not None
        assert compiled._received == library._received
