"""The loop that owns a bus and the wall clock, around the sans-IO ``DriveNode``."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import can

from plant_sim.node import DriveNode

IDLE_POLL_S = 0.01
"""Longest wait for a frame before time is passed to the node (heartbeats, free cycles)."""


def serve(
    bus: can.BusABC,
    node: DriveNode,
    *,
    stop: threading.Event | None = None,
    duration_s: float | None = None,
    clock: Callable[[], float] = time.monotonic,
    on_status: Callable[[DriveNode], None] | None = None,
    status_period_s: float = 0.5,
) -> None:
    """Run ``node`` on ``bus`` until ``stop`` is set or ``duration_s`` has passed.

    Frames the node returns are sent at once; a failed send is counted in
    ``node.status.rejected["send_failed"]`` and the loop goes on, as a drive on a noisy bus
    would.
    """
    start = clock()
    period = node.config.cycle_s if node.config.mode == "free" else IDLE_POLL_S
    _send_all(bus, node, node.start(start))
    next_status = start
    while not (stop is not None and stop.is_set()):
        now = clock()
        if duration_s is not None and now - start >= duration_s:
            break
        frame = bus.recv(timeout=min(period, IDLE_POLL_S))
        now = clock()
        if frame is None:
            # Time passes for the node only once what came meanwhile is in: a drive process
            # the host did not run for half a second would otherwise take its own pause for
            # a SYNC lost on the bus, and run a cycle on its own clock (a VM's stalls did).
            frame = bus.recv(timeout=0.0)
        out = node.on_frame(frame, now) if frame is not None else node.poll(now)
        _send_all(bus, node, out)
        if on_status is not None and now >= next_status:
            on_status(node)
            next_status = now + status_period_s


def _send_all(bus: can.BusABC, node: DriveNode, frames: list[can.Message]) -> None:
    for frame in frames:
        try:
            bus.send(frame)
        except can.CanError:
            node.status.rejected["send_failed"] += 1


def status_line(node: DriveNode) -> str:
    s = node.status
    state = "fault" if node.fault else ("enabled" if node.enabled else "disabled")
    rejected = sum(v for k, v in s.rejected.items() if k != "foreign")
    return (
        f"node {node.config.node_id} {node.config.mode} {node.nmt.name.lower()} | "
        f"cycle {s.cycles} | setpoint {node.setpoint_m_s:+.4f} m/s | "
        f"v {node.plant.velocity_m_s:+.4f} m/s | {state} | commands {s.accepted} | "
        f"rejected {rejected} | foreign {s.rejected['foreign']} | timeouts {s.timeouts}"
    )
