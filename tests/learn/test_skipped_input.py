"""`learn dataset`, `learn train` and `log export` say what they skipped; no windows is an error."""

import pytest

from trackd.cli import main
from trackd.log.reader import LogReader

from .conftest import demo_records, write_log

TINY = ["--window", "4", "--hidden", "8", "--batch", "16", "--steps", "5", "--threads", "1", "--no-progress"]


@pytest.fixture
def damaged(tmp_path):
    path = write_log(tmp_path / "run.tlog", sorted(demo_records(60, seed=1), key=lambda r: r.t))
    data = bytearray(path.read_bytes())
    offsets = [o for o, _ in LogReader(path).entries()]
    data[offsets[20] + 14] ^= 0x40  # one record's payload: its CRC fails
    path.write_bytes(bytes(data))
    return path, offsets


@pytest.mark.parametrize("verb", [["learn", "dataset", "--window", "4", "-o", "{out}.npz"],
                                  ["learn", "train", *TINY, "-o", "{out}.npz"],
                                  ["log", "export", "-o", "{out}.npz"]])
def test_skipped_bytes_are_reported_in_one_line(damaged, tmp_path, capsys, verb):
    path, offsets = damaged
    argv = [a.format(out=tmp_path / "out") for a in verb]
    assert main([*argv[:2], str(path), *argv[2:]]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("trackd")]
    (line,) = err
    size = offsets[21] - offsets[20]
    assert f"skipped {size} bytes in 1 ranges" in line and f"bytes {offsets[20]}..{offsets[21]}" in line and "crc mismatch" in line


def test_zero_windows_is_an_error_saying_why(tmp_path, capsys):
    path = write_log(tmp_path / "short.tlog", sorted(demo_records(12, seed=1), key=lambda r: r.t))
    for verb in (["learn", "dataset", str(path), "-o", str(tmp_path / "d.npz")], ["learn", "train", str(path), "--no-progress"]):
        assert main(verb) == 2
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert line.startswith("trackd: error: no windows: the window is 25 consecutive mobility ticks")
        assert "short.tlog has 12 mobility ticks" in line and "at most 12 consecutive" in line
    assert not (tmp_path / "d.npz").exists()
