"""Log lines journald can sort by priority, and the standard library's records in the same form."""

import json
import logging
import os

from trackd.logsetup import announce, configure_logging, get_logger


def lines(path):
    return [line for line in path.read_text().splitlines() if line.strip()]


def test_json_lines_carry_their_syslog_priority(tmp_path):
    path = tmp_path / "log"
    with path.open("w") as stream:
        configure_logging("debug", stream, json=True)
        log = get_logger("t")
        log.error("broke")
        log.warning("odd")
        log.info("fine")
        log.debug("detail")
    configure_logging("warning")
    assert [json.loads(line)["priority"] for line in lines(path)] == [3, 4, 6, 7]


def test_under_systemd_each_line_starts_with_the_journal_priority_prefix(tmp_path, monkeypatch):
    path = tmp_path / "log"
    with path.open("w") as stream:
        st = os.fstat(stream.fileno())
        monkeypatch.setenv("JOURNAL_STREAM", f"{st.st_dev}:{st.st_ino}")
        configure_logging("info", stream, json=True)
        get_logger("t").error("broke", detail=1)
        get_logger("t").info("fine")
    configure_logging("warning")
    got = lines(path)
    assert got[0].startswith("<3>{") and json.loads(got[0][3:])["event"] == "broke"
    assert got[1].startswith("<6>{")


def test_a_journal_stream_that_is_not_ours_adds_no_prefix(tmp_path, monkeypatch):
    monkeypatch.setenv("JOURNAL_STREAM", "1:2")
    path = tmp_path / "log"
    with path.open("w") as stream:
        configure_logging("info", stream, json=True)
        get_logger("t").info("fine")
    configure_logging("warning")
    assert lines(path)[0].startswith("{")


def test_stdlib_logging_goes_through_the_same_renderer_with_its_traceback(tmp_path):
    path = tmp_path / "log"
    with path.open("w") as stream:
        configure_logging("info", stream, json=True)
        try:
            raise OSError(24, "Too many open files")
        except OSError:
            logging.getLogger("asyncio").error("socket.accept() out of system resource", exc_info=True)
        logging.getLogger("serial").debug("below the level: not shown")
    configure_logging("warning")
    (line,) = lines(path)
    record = json.loads(line)
    assert record["logger"] == "asyncio" and record["priority"] == 3
    assert "Too many open files" in record["exception"]


def test_announce_shows_at_every_level(tmp_path):
    path = tmp_path / "log"
    with path.open("w") as stream:
        configure_logging("error", stream, json=True)
        get_logger("t").info("hidden")
        announce("trackd ready", socket="x")
    configure_logging("warning")
    (line,) = lines(path)
    assert json.loads(line)["event"] == "trackd ready"
