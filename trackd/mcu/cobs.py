"""Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999): frames without zero bytes.

An encoded frame never contains 0x00, so 0x00 can end every frame and a receiver that lost its
place resynchronises at the next one. Overhead: one byte per 254 bytes of data, at least one.
"""

from __future__ import annotations


def cobs_encode(data: bytes) -> bytes:
    out = bytearray([0])
    code_at, code = 0, 1
    last = len(data) - 1
    for i, byte in enumerate(data):
        if byte == 0:
            out[code_at] = code
            code_at, code = len(out), 1
            out.append(0)
        else:
            out.append(byte)
            code += 1
            if code == 0xFF:
                out[code_at] = code
                if i == last:
                    # The canonical form (Cheshire & Baker): data ending with a full 254-byte
                    # block gets no empty block after it. Decoders accept both.
                    return bytes(out)
                code_at, code = len(out), 1
                out.append(0)
    out[code_at] = code
    return bytes(out)


class CobsError(ValueError):
    pass


def cobs_decode(data: bytes | bytearray) -> bytes:
    """Inverse of :func:`cobs_encode` for one frame without its delimiter."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise CobsError("zero byte inside a frame")
        end = i + code
        if end > n:
            raise CobsError("code byte points past the end of the frame")
        chunk = data[i + 1 : end]
        if 0 in chunk:
            raise CobsError("zero byte inside a frame")
        out += chunk
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)
