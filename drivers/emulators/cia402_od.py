"""The object dictionary of one emulated CiA 402 servo drive, built in code for canopen's `LocalNode`.

Objects (CiA 301 communication area, CiA 402 drive profile):

| index | what | default |
|---|---|---|
| 0x1000 | device type | 0x00020192: CiA 402, servo drive |
| 0x1001 | error register | live |
| 0x1008 | manufacturer device name | "ftgrasp CiA 402 drive emulator" |
| 0x1016:01 | heartbeat consumer: node id << 16 \\| time (ms) | 0 (off) |
| 0x1017 | heartbeat producer time (ms) | 0 (off, as CiA 301 ships it) |
| 0x1018:01-04 | identity: vendor, product, revision, serial | see below |
| 0x1400-1 / 0x1600-1 | RPDO1-2 communication / mapping | RPDO1 0x200+n, controlword, asynchronous (255) |
| 0x1800-1 / 0x1A00-1 | TPDO1-2 communication / mapping | TPDO1 0x180+n, statusword, asynchronous (255) |
| 0x603F | error code | live |
| 0x6040 / 0x6041 | controlword / statusword | live |
| 0x605A | quick stop option code | 6: quick-stop ramp, then stay in quick stop active |
| 0x6060 / 0x6061 | modes of operation / display | 0 (no mode) |
| 0x6064 | position actual (counts) | live |
| 0x6065 | following error window (counts) | from the emulator's limit |
| 0x607A | target position (counts) | 0 |
| 0x60C2:01-02 | interpolation time period: value × 10^index s | 28, -3 (28 ms) |
| 0x6502 | supported drive modes | 0x80: cyclic synchronous position only |

PDOs 2 exist but are disabled (bit 31 of the COB-ID), like a drive fresh from the factory; PDOs 3-4 are absent.
The vendor id 0x00F7A5E5 is made up (not a CiA-assigned id), the product code reads "0402 0560".
"""

from __future__ import annotations

from typing import Any, cast

from canopen import objectdictionary as od
from canopen.objectdictionary import ObjectDictionary, ODArray, ODRecord, ODVariable

DEVICE_TYPE = 0x0002_0192
VENDOR_ID = 0x00F7_A5E5
PRODUCT_CODE = 0x0402_0560
REVISION = 0x0001_0000
DEVICE_NAME = "ftgrasp CiA 402 drive emulator"
PDO_INVALID = 0x8000_0000

#: Objects that may be mapped into a PDO (index, subindex) → size in bits.
MAPPABLE: dict[tuple[int, int], int] = {(0x6040, 0): 16, (0x6041, 0): 16, (0x6060, 0): 8, (0x6061, 0): 8,
                                        (0x6064, 0): 32, (0x607A, 0): 32, (0x603F, 0): 16}


def _var(name: str, index: int, sub: int, data_type: int, access: str, default: Any = None) -> ODVariable:
    var = ODVariable(name, index, sub)
    var.data_type = data_type
    var.access_type = access
    var.default = default
    var.pdo_mappable = (index, sub) in MAPPABLE
    return var


def _record(name: str, index: int, members: list[ODVariable]) -> ODRecord:
    record = ODRecord(name, index)
    for m in members:
        record.add_member(m)
    return record


def _pdo_comm(name: str, index: int, cob_id: int, tpdo: bool) -> ODRecord:
    members = [_var("Highest sub-index", index, 0, od.UNSIGNED8, "const", 5 if tpdo else 2),
               _var("COB-ID", index, 1, od.UNSIGNED32, "rw", cob_id),
               _var("Transmission type", index, 2, od.UNSIGNED8, "rw", 255)]
    if tpdo:
        members += [_var("Inhibit time", index, 3, od.UNSIGNED16, "rw", 0),
                    _var("Event timer", index, 5, od.UNSIGNED16, "rw", 0)]
    return _record(name, index, members)


def _pdo_map(name: str, index: int, entries: tuple[int, ...]) -> ODRecord:
    members = [_var("Number of entries", index, 0, od.UNSIGNED8, "rw", len(entries))]
    members += [_var(f"Entry {k}", index, k, od.UNSIGNED32, "rw", entries[k - 1] if k <= len(entries) else 0)
                for k in range(1, 9)]
    return _record(name, index, members)


def build_drive_od(node_id: int, *, serial: int, following_error_window: int, quick_stop_option: int = 6,
                   interpolation_period: tuple[int, int] = (28, -3)) -> ObjectDictionary:
    """The object dictionary of the drive at ``node_id`` (1-127), defaults as in the module's table.

    ``following_error_window`` is 0x6065 in counts; ``interpolation_period`` is 0x60C2 (value, index).
    """
    if not 1 <= node_id <= 127:
        raise ValueError(f"node id {node_id} out of range 1-127")
    d: ObjectDictionary = cast(Any, ObjectDictionary)()  # canopen leaves its constructor untyped
    d.node_id = node_id
    d.add_object(_var("Device type", 0x1000, 0, od.UNSIGNED32, "const", DEVICE_TYPE))
    d.add_object(_var("Error register", 0x1001, 0, od.UNSIGNED8, "ro", 0))
    d.add_object(_var("Manufacturer device name", 0x1008, 0, od.VISIBLE_STRING, "const", DEVICE_NAME))
    consumer = ODArray("Consumer heartbeat time", 0x1016)
    consumer.add_member(_var("Number of entries", 0x1016, 0, od.UNSIGNED8, "const", 1))
    consumer.add_member(_var("Consumer heartbeat time 1", 0x1016, 1, od.UNSIGNED32, "rw", 0))
    d.add_object(consumer)
    d.add_object(_var("Producer heartbeat time", 0x1017, 0, od.UNSIGNED16, "rw", 0))
    d.add_object(_record("Identity", 0x1018, [
        _var("Number of entries", 0x1018, 0, od.UNSIGNED8, "const", 4),
        _var("Vendor-ID", 0x1018, 1, od.UNSIGNED32, "ro", VENDOR_ID),
        _var("Product code", 0x1018, 2, od.UNSIGNED32, "ro", PRODUCT_CODE),
        _var("Revision number", 0x1018, 3, od.UNSIGNED32, "ro", REVISION),
        _var("Serial number", 0x1018, 4, od.UNSIGNED32, "ro", serial)]))
    for k in range(2):
        d.add_object(_pdo_comm(f"RPDO{k + 1} communication", 0x1400 + k,
                               (0x200 + 0x100 * k + node_id) | (PDO_INVALID if k else 0), tpdo=False))
        d.add_object(_pdo_map(f"RPDO{k + 1} mapping", 0x1600 + k, (0x6040_0010,) if k == 0 else ()))
        d.add_object(_pdo_comm(f"TPDO{k + 1} communication", 0x1800 + k,
                               (0x180 + 0x100 * k + node_id) | (PDO_INVALID if k else 0), tpdo=True))
        d.add_object(_pdo_map(f"TPDO{k + 1} mapping", 0x1A00 + k, (0x6041_0010,) if k == 0 else ()))
    d.add_object(_var("Error code", 0x603F, 0, od.UNSIGNED16, "ro", 0))
    d.add_object(_var("Controlword", 0x6040, 0, od.UNSIGNED16, "rw", 0))
    d.add_object(_var("Statusword", 0x6041, 0, od.UNSIGNED16, "ro", 0))
    d.add_object(_var("Quick stop option code", 0x605A, 0, od.INTEGER16, "rw", quick_stop_option))
    d.add_object(_var("Modes of operation", 0x6060, 0, od.INTEGER8, "rw", 0))
    d.add_object(_var("Modes of operation display", 0x6061, 0, od.INTEGER8, "ro", 0))
    d.add_object(_var("Position actual value", 0x6064, 0, od.INTEGER32, "ro", 0))
    d.add_object(_var("Following error window", 0x6065, 0, od.UNSIGNED32, "rw", following_error_window))
    d.add_object(_var("Target position", 0x607A, 0, od.INTEGER32, "rw", 0))
    value, index = interpolation_period
    d.add_object(_record("Interpolation time period", 0x60C2, [
        _var("Highest sub-index", 0x60C2, 0, od.UNSIGNED8, "const", 2),
        _var("Interpolation time period value", 0x60C2, 1, od.UNSIGNED8, "rw", value),
        _var("Interpolation time index", 0x60C2, 2, od.INTEGER8, "rw", index)]))
    d.add_object(_var("Supported drive modes", 0x6502, 0, od.UNSIGNED32, "ro", 1 << 7))
    return d
