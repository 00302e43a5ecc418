"""CRC-16/IBM-3740 (also known as CRC-16/CCITT-FALSE), the checksum of every MCU frame.

poly 0x1021, init 0xFFFF, refin false, refout false, xorout 0x0000; check value 0x29B1 for the
ASCII bytes ``123456789``. ``binascii.crc_hqx`` computes exactly this polynomial, unreflected,
from a given start value, in C; the bitwise form below is the one a firmware author copies
(docs/protocol.md), and the tests hold the two equal.
"""

from __future__ import annotations

import binascii

CRC16_POLY = 0x1021
CRC16_INIT = 0xFFFF
CRC16_CHECK = 0x29B1


def crc16_bitwise(data: bytes, crc: int = CRC16_INIT) -> int:
    """The reference form: one bit at a time, most significant bit first."""
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ CRC16_POLY) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def crc16(data: bytes | bytearray | memoryview, crc: int = CRC16_INIT) -> int:
    """CRC-16/IBM-3740 of ``data`` (pass a previous result as ``crc`` to continue a message)."""
    return binascii.crc_hqx(data, crc)
