"""A CANopen master that knows only the canopen package and the drive's EDS: no import of
ramprig. Resets node 1, reads its name and identity by SDO, reads its PDO maps, starts it,
enables it and commands 0.1 m/s by RPDO for 120 SYNC cycles, prints what came back (JSON).

    python tests/data/canopen_master.py EDS INTERFACE CHANNEL
"""

import json
import sys

import canopen


def main(eds: str, interface: str, channel: str) -> None:
    network = canopen.Network()
    network.connect(interface=interface, channel=channel)
    try:
        node = network.add_node(1, eds)
        node.sdo.RESPONSE_TIMEOUT = 5.0  # an emulated VM is slow
        node.nmt.send_command(0x81)
        node.nmt.wait_for_bootup(60)
        name = node.sdo["Manufacturer device name"].raw
        vendor = node.sdo["Identity object"]["Vendor-ID"].raw
        node.tpdo.read()
        node.rpdo.read()
        node.nmt.state = "OPERATIONAL"
        rpdo, tpdo = node.rpdo[1], node.tpdo[1]
        velocities, status = [], 0
        for k in range(120):
            rpdo["Device control word"].raw = 0x0009 if k < 3 else 0x0007
            rpdo["Velocity set-point"].raw = 1000  # 0.1 mm/s per count
            rpdo.transmit()
            network.sync.transmit()
            if tpdo.wait_for_reception(10.0) is None:
                raise SystemExit(f"no TPDO in cycle {k}")
            velocities.append(tpdo["Velocity actual value"].raw * 1e-6)
            status = tpdo["Device status word"].raw
        rpdo["Device control word"].raw = 0x0009
        rpdo["Velocity set-point"].raw = 0
        rpdo.transmit()
        network.sync.transmit()
        print(
            json.dumps({"name": name, "vendor": vendor, "status": status, "velocities": velocities})
        )
    finally:
        network.disconnect()


if __name__ == "__main__":
    main(*sys.argv[1:4])
