"""Policy files built to exhaust or crash the loader — a FIFO, /dev/zero, a zip bomb, a shape of
10**12, metadata nested 100,000 deep or holding 1e400 — are each refused with one line naming the
file, before any of their claimed size is allocated; no pickle is ever loaded."""

import io
import json
import os
import subprocess
import sys
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest
from numpy.lib import format as npy_format

from trackd.cli import main
from trackd.errors import InputError
from trackd.inference.policyfile import META_KEY, load_policy_file

SHIPPED = Path(__file__).resolve().parents[2] / "trackd" / "data" / "policies" / "mobility.npz"
TRACKD = str(Path(sys.executable).parent / "trackd")


def shipped_arrays():
    with np.load(SHIPPED, allow_pickle=False) as archive:
        arrays = {k: archive[k].copy() for k in archive.files}
    return arrays, json.loads(arrays.pop(META_KEY).tobytes())


def with_meta_text(path, text):
    """The shipped weights with ``text`` as the metadata's JSON (no hash: the loader must refuse first)."""
    arrays, _ = shipped_arrays()
    arrays[META_KEY] = np.frombuffer(text.encode(), dtype=np.uint8)
    np.savez(path, **arrays)
    return path


def with_meta(path, edit):
    _, meta = shipped_arrays()
    edit(meta)
    return with_meta_text(path, json.dumps(meta))


def npy_header(descr, shape):
    buf = io.BytesIO()
    npy_format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def with_member(path, name, data, compress=zipfile.ZIP_STORED):
    with zipfile.ZipFile(path, "w", compression=compress) as z:
        z.writestr(name, data)
    return path


def zip_bomb(path, inflated=300 << 20):
    """One member of zeros that inflates to ``inflated`` bytes from a few hundred kB."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        with z.open(f"{META_KEY}.npy", "w", force_zip64=inflated >= 1 << 31) as member:
            member.write(npy_header("|u1", (inflated,)))
            chunk = bytes(1 << 20)
            for _ in range(inflated >> 20):
                member.write(chunk)
    return path


def lying_bomb(path):
    """A member whose local and central headers declare 200 bytes but whose data inflates to 64 MB."""
    zip_bomb(path, 64 << 20)
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.infolist()[0]
    for signature, offset in ((b"PK\x03\x04", 22), (b"PK\x01\x02", 24)):
        start = data.find(signature)
        # zip64 sizes live in an extra field; make the member a plain one by rewriting both sizes.
        data[start + offset : start + offset + 4] = (200).to_bytes(4, "little")
    del info
    path.write_bytes(bytes(data))
    return path


def fifo(path):
    os.mkfifo(path)
    return path


HOSTILE = {
    "a FIFO": (fifo, "is a FIFO, not a regular file"),
    "/dev/zero": (lambda p: Path("/dev/zero"), "is a character device, not a regular file"),
    "a directory": (lambda p: (p.mkdir(), p)[1], "is a directory, not a regular file"),
    "a zip bomb": (zip_bomb, "(over 100:1): refused unread, as a zip bomb"),
    "a zip bomb within the size bound": (lambda p: zip_bomb(p, 32 << 20), "(over 100:1): refused unread, as a zip bomb"),
    "a stored member over the size bound": (
        lambda p: _stored_huge(p), "declares 268435584 bytes, over the 268435456 left of what a policy file may hold"),
    "a zip bomb that lies about its size": (lying_bomb, "not a readable policy file"),
    "a member declaring 10**12 elements (MemoryError)": (
        lambda p: with_member(p, f"{META_KEY}.npy", npy_header("|u1", (10**12,)) + b"{}"),
        "declares shape (1000000000000,) of uint8 (1000000000000 bytes), but holds 2"),
    "a member of negative shape": (
        lambda p: with_member(p, f"{META_KEY}.npy", npy_header("|u1", (-1,))), "declares shape (-1,), with a negative size"),
    "a member of 2**70 elements": (
        lambda p: with_member(p, f"{META_KEY}.npy", npy_header("<f4", (2**70,))), "declares shape (1180591620717411303424,)"),
    "an object array (a pickle)": (
        lambda p: with_member(p, f"{META_KEY}.npy", npy_header("|O", (1,)) + b"\x80\x04K\x01."),
        "holds dtype object, not plain numbers"),
    "a member that is not an array": (lambda p: with_member(p, "evil.py", b"print(1)"), "is not an .npy array"),
    "a bzip2 member": (lambda p: with_member(p, f"{META_KEY}.npy", npy_header("|u1", (2,)) + b"{}", zipfile.ZIP_BZIP2),
                       "uses compression method 12"),
    "not a zip at all": (lambda p: (p.write_bytes(b"\x00" * 4096), p)[1], "not a zip archive"),
    "1000 members": (lambda p: _many_members(p, 1000), "lists 1000 members, a policy file has at most"),
    "metadata nested 100,000 deep (RecursionError)": (
        lambda p: with_meta_text(p, '{"format": "trackd-policy", "p": ' + "[" * 100_000 + "]" * 100_000 + "}"),
        "policy metadata nests deeper than 32 levels"),
    "metadata nested 40 deep": (
        lambda p: with_meta_text(p, '{"p": ' + "[" * 40 + "]" * 40 + "}"), "policy metadata nests deeper than 32 levels"),
    "a window of 1e400 (OverflowError)": (
        lambda p: with_meta_text(p, json.dumps(shipped_arrays()[1]).replace('"window": 25', '"window": 1e400')),
        "spec window = inf, expected 1..10000"),
    "a window of 5000 digits": (
        lambda p: with_meta_text(p, json.dumps(shipped_arrays()[1]).replace('"window": 25', '"window": ' + "9" * 5000)),
        "policy metadata is damaged"),
    "no primitives (KeyError)": (lambda p: with_meta(p, lambda m: m.pop("primitives")), "primitives = None, expected"),
    "a primitive without a name (KeyError)": (
        lambda p: with_meta(p, lambda m: m["primitives"][0].pop("name")), "expected up to 64 objects with a name"),
    "no spec (KeyError)": (lambda p: with_meta(p, lambda m: m.pop("spec")), "spec is None, expected an object"),
    "a spec without a window (KeyError)": (lambda p: with_meta(p, lambda m: m["spec"].pop("window")),
                                           "spec window = None, expected 1..10000"),
    "a spec that is a list": (lambda p: with_meta(p, lambda m: m.__setitem__("spec", [1])), "spec is [1], expected"),
    "a network no tick can run": (
        lambda p: with_meta(p, lambda m: m["spec"].update(hidden=4096, window=10_000)),
        "over the 1.28e+08 a 10 Hz tick holds"),
    "metadata that is a list": (lambda p: with_meta_text(p, "[]"), "its metadata is a list, not an object"),
    "metadata of float64": (lambda p: _meta_array(p, np.zeros(3)), "__meta__ is float64 of shape (3,)"),
}


def _stored_huge(path):
    """A stored (uncompressed) member whose headers declare 256 MiB + 128 bytes; the data is not there."""
    with_member(path, f"{META_KEY}.npy", b"x" * 1000)
    data = bytearray(path.read_bytes())
    for signature, offset in ((b"PK\x03\x04", 18), (b"PK\x01\x02", 20)):
        start = data.find(signature)
        data[start + offset : start + offset + 8] = ((256 << 20) + 128).to_bytes(4, "little") * 2
    path.write_bytes(bytes(data))
    return path


def _many_members(path, n):
    with zipfile.ZipFile(path, "w") as z:
        for i in range(n):
            z.writestr(f"a{i}.npy", b"")
    return path


def _meta_array(path, array):
    arrays, _ = shipped_arrays()
    arrays[META_KEY] = array
    np.savez(path, **arrays)
    return path


@pytest.fixture(params=sorted(HOSTILE))
def hostile(request, tmp_path):
    build, expected = HOSTILE[request.param]
    return build(tmp_path / "hostile.npz"), expected


def test_each_hostile_policy_file_is_one_line_naming_it(hostile):
    path, expected = hostile
    tracemalloc.start()
    try:
        with pytest.raises(InputError) as exc:
            load_policy_file(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    text = str(exc.value)
    assert "\n" not in text and text.startswith(f"{path}: ") and expected in text, text
    # Nothing the file claims is allocated: the shipped weights are 220 kB, the bombs 64 MB to 1 TB.
    assert peak < 16 << 20, peak


def test_learn_info_refuses_each_with_exit_2(hostile, capsys):
    path, expected = hostile
    assert main(["learn", "info", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and err.startswith(f"trackd: error: {path}: ") and expected in err


@pytest.mark.parametrize("kind", ["fifo", "zero"])
def test_config_check_and_the_daemon_start_refuse_a_model_that_is_not_a_file(tmp_path, kind):
    model = fifo(tmp_path / "model.npz") if kind == "fifo" else Path("/dev/zero")
    config = tmp_path / "trackd.toml"
    config.write_text(
        '[daemon]\nruntime_dir = "run"\nstate_dir = "state"\n[link]\ntransport = "sim"\n'
        '[control]\nsocket = "run/ctl.sock"\ngroup = ""\n'
        f'[policies.mobility]\nplugin = "lstm"\n[policies.mobility.options]\nmodel = "{model}"\n'
    )
    what = "a FIFO" if kind == "fifo" else "a character device"
    for argv in (["config", "check", str(config)], ["run", "--config", str(config)]):
        # A hang would be the bug: the timeout only keeps the suite from waiting for ever on it.
        out = subprocess.run([TRACKD, *argv], capture_output=True, text=True, cwd=tmp_path, timeout=120)
        lines = out.stderr.splitlines()
        assert out.returncode == 2, (argv, out.stderr)
        assert len(lines) == 1 and f"{model}: is {what}, not a regular file" in lines[0], (argv, out.stderr)
