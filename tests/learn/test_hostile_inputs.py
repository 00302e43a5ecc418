"""The learning tools' other inputs — a dataset, a training report, a checkpoint — are refused in one line, exit 2, when they are a FIFO or a device, a zip bomb, or JSON
nested past any report's depth; none hangs or raises MemoryError or RecursionError."""

import io
import os
import zipfile
from pathlib import Path

import pytest
from numpy.lib import format as npy_format

from trackd.cli import main


def fifo(tmp_path, name):
    path = tmp_path / name
    os.mkfifo(path)
    return path


def bomb(path, inflated=64 << 20):
    header = io.BytesIO()
    npy_format.write_array_header_1_0(header, {"descr": "<f4", "fortran_order": False, "shape": (inflated // 4,)})
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        with z.open("x.npy", "w") as member:
            member.write(header.getvalue())
            for _ in range(inflated >> 20):
                member.write(bytes(1 << 20))
    return path


def one_line(capsys, argv, expected):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and err.startswith("trackd: error: ") and expected in err, (code, err)


@pytest.mark.parametrize("kind", ["fifo", "zero"])
def test_learn_train_refuses_a_dataset_that_is_not_a_file(tmp_path, capsys, kind):
    path = fifo(tmp_path, "set.npz") if kind == "fifo" else Path("/dev/zero")
    if kind == "zero":  # train takes a dataset by its .npz suffix
        path = tmp_path / "zero.npz"
        path.symlink_to("/dev/zero")
    what = "a FIFO" if kind == "fifo" else "a character device"
    one_line(capsys, ["learn", "train", path, "--steps", "1", "-o", tmp_path / "p.npz"], f"is {what}, not a regular file")


def test_learn_train_refuses_a_dataset_that_is_a_zip_bomb(tmp_path, capsys):
    path = bomb(tmp_path / "set.npz")
    one_line(capsys, ["learn", "train", path, "--steps", "1", "-o", tmp_path / "p.npz"],
             "(over 100:1): refused unread, as a zip bomb")


@pytest.mark.parametrize("content", ["fifo", "deep", "zero"])
def test_learn_plot_refuses_a_report_that_is_not_one(tmp_path, capsys, content):
    if content == "fifo":
        path, expected = fifo(tmp_path, "r.json"), "is a FIFO, not a regular file"
    elif content == "zero":
        path, expected = Path("/dev/zero"), "is a character device, not a regular file"
    else:
        path, expected = tmp_path / "r.json", "not a training report (nested too deep)"
        path.write_text("[" * 100_000 + "]" * 100_000)
    one_line(capsys, ["learn", "plot", path, "-o", tmp_path / "c.png"], expected)


def test_learn_export_refuses_a_checkpoint_that_is_a_fifo(tmp_path, capsys):
    pytest.importorskip("torch")
    path = fifo(tmp_path, "c.pt")
    one_line(capsys, ["learn", "export", path, "--mode", "mobility", "-o", tmp_path / "p.npz"],
             "is a FIFO, not a regular file; give the checkpoint itself")

