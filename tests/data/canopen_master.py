"""A CANopen master that knows only the canopen package and the drive's EDS: no import of
ramprig. Resets node 1, reads its name and identity by SDO, reads its PDO maps, starts it,
enables it and commands 0.1 m/s by RPDO for 120 SYNC cycles, prints what came back (JSON).

    python tests/data/canopen_master.py EDS INTERFACE CHANNEL

The boot-up and the TPDOs are taken by callbacks, not by canopen's wait_for_bootup and
wait_for_reception: those start listening only when called, and on a slow (emulated) machine
the drive's answer can come between the request and the wait, which then times out.
"""

import json
import queue
import sys
import threading

import canopen

BOOT_UP = 0x00


def drive(eds: str, interface: str, channel: str) -> dict:
    """What the drive said: its name and vendor by SDO, its last status word, the velocities."""
    network = canopen.Network()
    network.connect(interface=interface, channel=channel)
    try:
        node = network.add_node(1, eds)
        node.sdo.RESPONSE_TIMEOUT = 5.0  # an emulated VM is slow
        booted = threading.Event()
        node.nmt.add_heartbeat_callback(lambda state: state == BOOT_UP and booted.set())
        node.nmt.send_command(0x81)
        if not booted.wait(60):
            raise SystemExit("no boot-up within 60 s of the NMT reset")
        name = node.sdo["Manufacturer device name"].raw
        vendor = node.sdo["Identity object"]["Vendor-ID"].raw
        product = node.sdo["Identity object"]["Product code"].raw
        node.tpdo.read()
        node.rpdo.read()
        node.nmt.state = "OPERATIONAL"
        rpdo, tpdo = node.rpdo[1], node.tpdo[1]
        received: queue.Queue[tuple[int, int]] = queue.Queue()
        tpdo.add_callback(
            lambda m: received.put((m["Velocity actual value"].raw, m["Device status word"].raw))
        )
        velocities, status = [], 0
        for k in range(120):
            rpdo["Device control word"].raw = 0x0009 if k < 3 else 0x0007
            rpdo["Velocity set-point"].raw = 1000  # 0.1 mm/s per count
            rpdo.transmit()
            network.sync.transmit()
            try:
                velocity_um_s, status = received.get(timeout=10.0)
            except queue.Empty:
                raise SystemExit(f"no TPDO in cycle {k}") from None
            velocities.append(velocity_um_s * 1e-6)
        rpdo["Device control word"].raw = 0x0009
        rpdo["Velocity set-point"].raw = 0
        rpdo.transmit()
        network.sync.transmit()
        return {
            "name": name,
            "vendor": vendor,
            "product": product,
            "status": status,
            "velocities": velocities,
        }
    finally:
        network.disconnect()


if __name__ == "__main__":
    print(json.dumps(drive(*sys.argv[1:4])))
