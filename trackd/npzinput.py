"""Reading an ``.npz`` a user gave (a policy file, a dataset) without trusting its sizes.

``np.load`` trusts the archive: a member that inflates to gigabytes (a zip bomb), or an ``.npy``
header declaring a shape of 10**12 elements, is allocated before anything is refused. Here the
zip's own directory is read first and every member is bounded before a byte of it is inflated:

- the number of members (from the end-of-central-directory record, before the directory is parsed);
- each member's declared size against what is left of the archive's budget, its compression
  method (stored or deflate) and its ratio (deflate cannot honestly exceed about 1032:1; trained
  weights and JSON come nowhere near :data:`MAX_RATIO`);
- each ``.npy`` header (numpy's own parser, with its header-size cap): a plain numeric dtype,
  never an object or pickle, and a shape whose bytes are exactly what the member holds.

Only then is the member read, at most its declared size (zipfile stops there and checks the CRC).
No pickle is ever loaded.
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy.lib import format as npy_format

from trackd.errors import InputError

#: No member of a policy file or a dataset inflates more than this; deflate's own limit is ~1032.
MAX_RATIO = 100
#: Below this a member's ratio is not checked (a small JSON member may compress well).
_RATIO_FREE_BYTES = 64 * 1024
#: numpy's own default cap on an .npy header.
_MAX_NPY_HEADER = 10_000
_DTYPE_KINDS = frozenset("biuf")


def _member_count(f: BinaryIO) -> int | None:
    """Entries the end-of-central-directory record declares; None when there is none (not a zip)."""
    end_record = getattr(zipfile, "_EndRecData", None)
    if end_record is None:  # pragma: no cover - a zipfile without it: the limits below still hold
        return 0
    record = end_record(f)
    return None if record is None else int(record[zipfile._ECD_ENTRIES_TOTAL])  # type: ignore[attr-defined]


def read_npz(f: BinaryIO, path: str | Path, what: str, *, max_members: int, max_bytes: int) -> dict[str, np.ndarray]:
    """The arrays of the ``.npz`` open in ``f`` (seekable), by member name without ``.npy``.

    ``what`` names the file in errors ("policy file", "dataset"); every refusal is one
    :class:`InputError` line naming ``path`` and the member."""
    bad = f"{path}: not a readable {what}"
    try:
        count = _member_count(f)
        f.seek(0)
        if count is None:
            raise InputError(f"{bad} (not a zip archive, as .npz files are)")
        if count > max_members:
            raise InputError(f"{bad}: its archive lists {count} members, a {what} has at most {max_members}")
        with zipfile.ZipFile(f) as archive:
            infos = archive.infolist()
            if len(infos) > max_members:
                raise InputError(f"{bad}: its archive lists {len(infos)} members, a {what} has at most {max_members}")
            budget = max_bytes
            names: set[str] = set()
            for info in infos:
                _check_member(info, bad, what, budget, names)
                budget -= info.file_size
            return {info.filename.removesuffix(".npy"): _read_member(archive, info, bad) for info in infos}
    except InputError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, ValueError, OSError, EOFError,
            KeyError, OverflowError, MemoryError, RecursionError, SyntaxError) as exc:
        raise InputError(f"{bad} (damaged or not .npz: {type(exc).__name__}: {_clip(exc)})") from None


def _check_member(info: zipfile.ZipInfo, bad: str, what: str, budget: int, names: set[str]) -> None:
    name = info.filename
    if not name.endswith(".npy") or name in names:
        raise InputError(f"{bad}: member {_clip(name)!r} is {'a duplicate' if name in names else 'not an .npy array'}")
    names.add(name)
    if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
        raise InputError(f"{bad}: member {name!r} uses compression method {info.compress_type}, "
                         "not stored or deflate as numpy writes")
    if info.file_size > _RATIO_FREE_BYTES and info.file_size > MAX_RATIO * max(info.compress_size, 1):
        raise InputError(f"{bad}: member {name!r} would inflate {info.compress_size} bytes to "
                         f"{info.file_size} (over {MAX_RATIO}:1): refused unread, as a zip bomb")
    if info.file_size > budget:
        raise InputError(f"{bad}: member {name!r} declares {info.file_size} bytes, over the "
                         f"{budget} left of what a {what} may hold")
    if info.compress_type == zipfile.ZIP_STORED and info.file_size != info.compress_size:
        raise InputError(f"{bad}: member {name!r} is stored but declares {info.file_size} bytes "
                         f"in {info.compress_size}")


def _read_member(archive: zipfile.ZipFile, info: zipfile.ZipInfo, bad: str) -> np.ndarray:
    name = info.filename
    with archive.open(info) as member:
        version = npy_format.read_magic(member)
        if version == (1, 0):
            shape, fortran, dtype = npy_format.read_array_header_1_0(member, max_header_size=_MAX_NPY_HEADER)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = npy_format.read_array_header_2_0(member, max_header_size=_MAX_NPY_HEADER)
        else:  # pragma: no cover - read_magic accepts only these today
            raise InputError(f"{bad}: member {name!r} is .npy version {version}")
        if dtype.hasobject or dtype.kind not in _DTYPE_KINDS or dtype.fields is not None or dtype.subdtype is not None:
            raise InputError(f"{bad}: member {name!r} holds dtype {dtype}, not plain numbers")
        if any(int(d) < 0 for d in shape):
            raise InputError(f"{bad}: member {name!r} declares shape {shape}, with a negative size")
        header_bytes = member.tell()
        nbytes = math.prod(int(d) for d in shape) * dtype.itemsize  # Python ints: no overflow
        if header_bytes + nbytes != info.file_size:
            raise InputError(f"{bad}: member {name!r} declares shape {shape} of {dtype} ({nbytes} bytes), "
                             f"but holds {info.file_size - header_bytes}")
        buffer = bytearray(nbytes)
        if member.readinto(buffer) != nbytes:
            raise InputError(f"{bad}: member {name!r} ends before its {nbytes} bytes")
    return np.frombuffer(buffer, dtype=dtype).reshape(shape, order="F" if fortran else "C")


def _clip(value: object, n: int = 80) -> str:
    text = str(value)
    return text if len(text) <= n else text[: n - 3] + "..."
