"""Opening a python-can bus, for both sides: python-can's precedence, readable failures.

What is given (command-line flags over the config's ``[bus]``) is passed to python-can,
which fills the rest from ``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE`` and its
config files, in that order (``can.util.load_config``). ``resolved`` says what that gives,
so the rig knows a virtual bus however it was chosen; ``open_bus`` turns python-can's
assorted exceptions into one sentence naming what to change; its virtual bus is
``ramprig_configs.virtualbus``'s (the same channels, no deep copy a frame).
"""

from __future__ import annotations

import contextlib
import errno
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ramprig_configs.errors import ConfigError, one_line


class BusOpenError(ConfigError):
    """The CAN bus cannot be opened as configured."""


def describe(kwargs: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in kwargs.items()) or "python-can's configuration"


def resolved(kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """The bus python-can would open for ``kwargs``: interface, channel and the rest."""
    import can

    try:
        return dict(can.util.load_config(config=dict(kwargs)))
    except can.CanInterfaceNotImplementedError as exc:
        if not kwargs.get("interface") and '"None"' in str(exc):
            raise BusOpenError(
                "no CAN interface given: pass -i/--interface (e.g. socketcan, virtual), or "
                "set [bus] interface, CAN_INTERFACE or a python-can config file"
            ) from None
        raise BusOpenError(f"cannot open the CAN bus ({describe(kwargs)}): {exc}") from None


def check_options(interface: str, options: Mapping[str, Any]) -> None:
    """Backend options the interface's bus does not take are refused by name: python-can
    passes unknown keyword arguments on and many backends ignore them, so a misspelt
    ``receive_own_mesages`` would silently do nothing. Unknown when the backend cannot be
    imported (a vendor driver missing): then python-can's own error says so."""
    import importlib
    import inspect

    import can

    where = can.interfaces.BACKENDS.get(interface)
    if where is None or not options:
        return
    try:
        cls = getattr(importlib.import_module(where[0]), where[1])
    except Exception:
        return
    named: set[str] = set()
    for klass in inspect.getmro(cls):
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        with contextlib.suppress(TypeError, ValueError):
            for p in inspect.signature(init).parameters.values():
                if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) and p.name != "self":
                    named.add(p.name)
    unknown = sorted(set(options) - named)
    if unknown:
        takes = ", ".join(sorted(named - {"channel"})) or "no options"
        raise BusOpenError(
            f"bus.options.{unknown[0]}: not an option of python-can's {interface} bus "
            f"(it takes: {takes})"
        )


def open_bus(kwargs: Mapping[str, Any], options: Mapping[str, Any] | None = None) -> Any:
    """``options``: the ones from ``[bus.options]`` among ``kwargs``, checked by name."""
    import can

    config = resolved(kwargs)
    interface = config.get("interface")
    if interface is not None and options:
        check_options(str(interface), options)
    try:
        if interface == "virtual":  # python-can's, without its per-frame deep copy
            from ramprig_configs.virtualbus import VirtualBus

            channel = config.pop("channel", None)
            config.pop("interface")
            return VirtualBus(**config) if channel is None else VirtualBus(channel, **config)
        return can.Bus(**kwargs)
    except TypeError as exc:
        if "channel" in str(exc) and config.get("channel") is None:
            raise BusOpenError(
                f"interface {interface} needs a channel: pass -c/--channel (or set [bus] "
                "channel or CAN_CHANNEL)"
            ) from None
        raise BusOpenError(
            f"cannot open the CAN bus ({describe(kwargs)}): {one_line(exc)}"
        ) from None
    except (can.CanError, ValueError, OSError, ImportError) as exc:
        raise BusOpenError(
            f"cannot open the CAN bus ({describe(kwargs)}): {one_line(exc)}"
            + _socketcan_hint(interface, config.get("channel"), exc)
        ) from None


def _socketcan_hint(interface: Any, channel: Any, exc: BaseException) -> str:
    """What to do about the kernel's three answers a SocketCAN bench meets first."""
    if interface != "socketcan":
        return ""
    number = getattr(exc, "errno", None) or getattr(exc.__cause__, "errno", None)
    if number == errno.EAFNOSUPPORT:
        return (
            "; this kernel has no SocketCAN: load it (modprobe can_raw, and vcan for a "
            "virtual bus), or run the rig on a machine with CAN"
        )
    if number == errno.ENODEV:
        return (
            f"; there is no CAN interface {channel} here (ip -details link show lists them; "
            f"a virtual one: ip link add dev {channel} type vcan && ip link set up {channel})"
        )
    if number == errno.ENETDOWN:
        return f"; {channel} is down: ip link set {channel} up type can bitrate <bit/s>"
    return ""


def quiet_library_logs() -> None:
    """python-can and canopen log warnings (a missing vendor driver, a retried SDO) that the
    CLIs' one-line errors already say better; ``--debug`` leaves them on."""
    import logging

    for name in ("can", "canopen"):
        logging.getLogger(name).addHandler(logging.NullHandler())
        logging.getLogger(name).propagate = False


@dataclass(frozen=True)
class CanLink:
    """A SocketCAN interface as the kernel has it (iproute2's JSON): what python-can never
    sees, because the interface is set up with ``ip link``, not through it."""

    bitrate: int | None
    state: str | None
    """The controller's error state: ERROR-ACTIVE, ERROR-WARNING, ERROR-PASSIVE, BUS-OFF."""


def socketcan_link(bus: Mapping[str, Any]) -> CanLink | None:
    """The SocketCAN interface of ``bus`` (python-can's arguments), or None: not SocketCAN,
    no such interface, no ``ip``, or no CAN controller behind it (a vcan)."""
    if bus.get("interface") != "socketcan" or not bus.get("channel"):
        return None
    import json
    import subprocess

    try:
        shown = subprocess.run(
            ["ip", "-details", "-json", "link", "show", "dev", str(bus["channel"])],
            capture_output=True, text=True, timeout=2, check=True,
        )  # fmt: skip
        return can_link(json.loads(shown.stdout))
    except (OSError, subprocess.SubprocessError, ValueError):
        return None


def can_link(links: Any) -> CanLink | None:
    """A CAN controller's link in iproute2's JSON (``linkinfo.info_data``), or None."""
    try:
        data = links[0]["linkinfo"]["info_data"]
    except (KeyError, IndexError, TypeError):
        return None
    if not isinstance(data, dict):
        return None
    timing = data.get("bittiming")
    bitrate = timing.get("bitrate") if isinstance(timing, dict) else None
    state = data.get("state")
    return CanLink(
        bitrate=bitrate if isinstance(bitrate, int) and bitrate > 0 else None,
        state=state if isinstance(state, str) else None,
    )
