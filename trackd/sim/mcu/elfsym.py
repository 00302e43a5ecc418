"""The symbol table of an AVR firmware's ELF file, enough to find a variable in its RAM.

avr-gcc links data at 0x800000 + the data-space address; :func:`data_address` undoes that.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from trackd.errors import InputError

EM_AVR = 83
#: Data-space symbols sit at this offset in an AVR ELF's address space.
DATA_OFFSET = 0x800000


@dataclass(frozen=True, slots=True)
class Symbol:
    name: str
    value: int
    size: int


def check_avr_elf(path: str) -> bytes:
    """The file's bytes, or one line saying why it is no AVR firmware."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise InputError(f"{path}: {e.strerror}; build the firmware with: make -C firmware") from None
    if data[:4] != b"\x7fELF" or len(data) < 52:
        raise InputError(f"{path}: not an ELF file (byte 0 is not \\x7fELF); pass the .elf, not the .hex")
    if data[4] != 1 or data[5] != 1:
        raise InputError(f"{path}: not a 32-bit little-endian ELF (byte 4..5); is it an AVR build?")
    machine = struct.unpack_from("<H", data, 18)[0]
    if machine != EM_AVR:
        raise InputError(f"{path}: ELF for machine {machine}, not AVR ({EM_AVR}); build it with avr-gcc (make -C firmware)")
    return data


def read_symbols(path: str) -> dict[str, Symbol]:
    """Every named symbol of the ELF at ``path``."""
    data = check_avr_elf(path)
    shoff = struct.unpack_from("<I", data, 32)[0]
    shentsize, shnum = struct.unpack_from("<HH", data, 46)
    sections = [struct.unpack_from("<IIIIIIIIII", data, shoff + i * shentsize) for i in range(shnum)]
    symbols: dict[str, Symbol] = {}
    for sh in sections:
        if sh[1] != 2:  # SHT_SYMTAB
            continue
        strtab = sections[sh[6]]
        str_off = strtab[4]
        for off in range(sh[4], sh[4] + sh[5], 16):
            name_off, value, size = struct.unpack_from("<III", data, off)
            if not name_off:
                continue
            end = data.index(b"\0", str_off + name_off)
            name = data[str_off + name_off:end].decode("ascii", "replace")
            symbols.setdefault(name, Symbol(name, value, size))
    return symbols


def data_address(symbol: Symbol) -> int:
    """The data-space (RAM) address of a variable's symbol."""
    return symbol.value - DATA_OFFSET if symbol.value >= DATA_OFFSET else symbol.value
