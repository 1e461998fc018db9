"""What the RS-485 drivers and their pty emulators share: opening a pyserial port, and CRC-16/MODBUS.

`open_port` turns pyserial's failures into a `DriverError` that says what to check (the URL form, a missing
adapter, a port another program holds, the dialout group). `crc16_modbus` and `with_crc` are the checksum of
Modbus RTU frames and of the Robotiq FT 300's stream frames.
"""

from __future__ import annotations

import errno
from typing import Any

import serial

from ftgrasp.errors import DriverError


def open_port(url: str, baudrate: int, timeout_s: float, *, parity: str = "N", stopbits: int = 1,
              adapter: str = "adapter") -> Any:
    """Open a pyserial URL (device path, ``socket://``, ``rfc2217://``) at 8 data bits; raise `DriverError` saying
    what to check. Returns the pyserial port object (exclusively locked when it is a local device).

    ``adapter`` names the hardware in the missing-port message (``"is the RS-485 adapter plugged in?"``).
    """
    try:
        return serial.serial_for_url(url, baudrate=baudrate, bytesize=8, parity=parity, stopbits=stopbits,
                                     timeout=timeout_s, write_timeout=1.0, exclusive=True)
    except ValueError as exc:  # an unknown URL scheme or an unsupported setting
        raise DriverError(f"cannot open {url!r}: {exc}; use a device path (/dev/ttyUSB0), socket://host:port "
                          "or rfc2217://host:port") from exc
    except serial.SerialException as exc:
        code = exc.errno
        if code == errno.ENOENT:
            msg = f"no such port {url}: is the {adapter} plugged in? ls /dev/serial/by-id"
        elif code in (errno.EBUSY, errno.EAGAIN):
            msg = f"{url} is busy: another program has it open (find it with `fuser {url}`)"
        elif code == errno.EACCES:
            msg = (f"permission denied on {url}: add yourself to the dialout group "
                   "(sudo usermod -aG dialout $USER, then log in again)")
        else:
            msg = f"cannot open {url}: {exc}: check the port name, or that the serial server is up"
        raise DriverError(msg) from exc


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16_modbus(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/MODBUS (reflected polynomial 0xA001, init 0xFFFF); ``b"123456789"`` gives 0x4B37.

    On the wire it is sent low byte first.
    """
    crc = 0xFFFF
    for b in bytes(data):
        crc = (crc >> 8) ^ _CRC_TABLE[(crc ^ b) & 0xFF]
    return crc


def with_crc(body: bytes) -> bytes:
    """``body`` followed by its CRC, low byte first."""
    return body + crc16_modbus(body).to_bytes(2, "little")
