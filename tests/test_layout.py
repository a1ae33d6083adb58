"""The compiled layout encodes and decodes every frame as cantools does, to the bit and the
type, and leaves to cantools what it does not compile."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ramprig_configs import path
from ramprig_configs.contract import Contract
from ramprig_configs.layout import Layout

DB = cantools.database.load_file(str(path("drive.dbc")))
COMPILED = [m for m in DB.messages if m.signals]


def outcome(encode: Any) -> tuple[str, Any]:
    """What an encode gives: the payload, or its error (an overflow's wording is
    bitstruct's, so only its kind)."""
    try:
        return "payload", bytes(encode())
    except OverflowError:
        return "overflow", None
    except cantools.database.errors.EncodeError as exc:
        return "refused", str(exc)


@st.composite
def message_values(draw: st.DrawFn) -> tuple[Any, dict[str, float], bool]:
    """A message and values for its signals up to 10 % beyond their DBC range, some of
    them whole numbers."""
    msg = draw(st.sampled_from(COMPILED))
    values: dict[str, float] = {}
    for s in msg.signals:
        span = s.maximum - s.minimum
        value = draw(st.floats(s.minimum - 0.1 * span, s.maximum + 0.1 * span))
        values[s.name] = round(value) if draw(st.booleans()) else value
    return msg, values, draw(st.booleans())


@settings(max_examples=400, deadline=None)
@given(message_values())
def test_a_layout_encodes_as_cantools(case: tuple[Any, dict[str, float], bool]) -> None:
    msg, values, strict = case
    layout = Layout.of(msg)
    assert layout is not None
    assert outcome(lambda: layout.encode(values, strict)) == outcome(
        lambda: msg.encode(values, strict=strict)
    )


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(COMPILED), st.data())
def test_a_layout_decodes_as_cantools(msg: Any, data: st.DataObject) -> None:
    payload = data.draw(st.binary(min_size=msg.length, max_size=msg.length))
    layout = Layout.of(msg)
    assert layout is not None
    ours, theirs = layout.decode(payload), msg.decode(payload, decode_choices=False)
    assert ours == theirs
    assert [type(v) for v in ours.values()] == [type(v) for v in theirs.values()]
    assert layout.decode(payload, scaling=False) == msg.decode(
        payload, decode_choices=False, scaling=False
    )


def test_a_wrong_length_is_refused_as_cantools_refuses_it() -> None:
    msg = DB.get_message_by_name("DriveFeedback")
    layout = Layout.of(msg)
    assert layout is not None
    with pytest.raises(cantools.database.errors.DecodeError, match="Wrong data size: 4"):
        layout.decode(b"1234")


def test_a_big_endian_signal_stays_with_cantools(tmp_path: Path) -> None:
    text = path("drive.dbc").read_text()
    old = " SG_ VelocitySetpoint : 16|16@1- (0.0001,0)"
    assert old in text
    dbc = tmp_path / "motorola.dbc"
    dbc.write_text(text.replace(old, " SG_ VelocitySetpoint : 23|16@0- (0.0001,0)"))
    contract = Contract.load(dbc)
    msg = contract.message("command")
    assert Layout.of(msg) is None
    values = {"CRC": 0, "AliveCounter": 3, "Enable": 1, "VelocitySetpoint": -0.5, "Cycle": 7}
    payload = contract.encode("command", values)
    assert payload == bytes(msg.encode(values))
    assert payload[2:4] == (-5000).to_bytes(2, "big", signed=True)
    assert contract.decode("command", payload)["VelocitySetpoint"] == pytest.approx(-0.5)


@settings(max_examples=100, deadline=None)
@given(message_values(), st.data())
def test_a_layout_with_keys_takes_and_gives_the_callers_names(
    case: tuple[Any, dict[str, float], bool], data: st.DataObject
) -> None:
    """Renamed signals as cantools encodes them by the DBC's names; a signal the caller
    does not name goes out at its initial value (or 0) and is not decoded; other keys are
    ignored."""
    msg, values, _ = case
    named = data.draw(st.sets(st.sampled_from([s.name for s in msg.signals])))
    keys = {name: f"ours.{name}" for name in named}
    layout = Layout.of(msg, keys)
    assert layout is not None
    given_values = {keys[n]: v for n, v in values.items() if n in keys} | {"unrelated": 1.0}
    defaults = {s.name: s.initial if s.initial is not None else 0 for s in msg.signals}
    by_dbc = defaults | {n: v for n, v in values.items() if n in keys}
    ours, theirs = outcome(lambda: layout.encode(given_values)), outcome(lambda: msg.encode(by_dbc))
    assert ours == theirs
    if ours[0] == "payload":
        decoded = msg.decode(ours[1], decode_choices=False)
        assert layout.decode(ours[1]) == {keys[n]: v for n, v in decoded.items() if n in keys}


def test_a_64_bit_identity_signal_is_encoded_to_the_bit() -> None:
    """An integer beyond a float's 53 bits goes out as cantools sends it (no division)."""
    from cantools.database import Message, Signal

    big = Signal("Big", start=0, length=64, is_signed=False)
    msg = Message(frame_id=0x123, name="Wide", length=8, signals=[big])
    layout = Layout.of(msg)
    assert layout is not None
    value = 2**60 + 1
    payload = layout.encode({"Big": value})
    assert payload == bytes(msg.encode({"Big": value}))
    assert layout.decode(payload) == {"Big": value} == msg.decode(payload)
