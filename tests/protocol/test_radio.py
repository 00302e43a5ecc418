"""The simulated SPP radio: latency within its bounds, gaps, never a reordering; and a live run."""

from __future__ import annotations

import subprocess
import sys

import pytest

from trackd.config.settings import parse_options
from trackd.errors import ConfigErrors
from trackd.interfaces import LinkState
from trackd.sim.mcu.radio import Radio, RadioSettings

from .test_pty_link import run_link_against_mcu, until

SPP = RadioSettings(kind="spp", gap_every_s=2.0, seed=4)


def deliveries(radio: Radio, seconds: float, every: float = 0.005) -> list[tuple[float, float, int]]:
    """(sent, arrived, index) for one chunk sent every ``every`` seconds."""
    sent, out, t, i = {}, [], 0.0, 0
    while t < seconds:
        radio.send("to_host", i.to_bytes(4, "little"), t)
        sent[i] = t
        for k in range(0, len(arrived := radio.due("to_host", t)), 4):
            j = int.from_bytes(arrived[k : k + 4], "little")
            out.append((sent[j], t, j))
        t, i = round(t + every, 6), i + 1
    return out


def test_spp_delivers_in_order_within_its_latency_and_holds_bytes_through_a_gap():
    radio = Radio(SPP)
    out = deliveries(radio, 20.0)
    assert [j for _, _, j in out] == sorted(j for _, _, j in out)  # never reordered
    assert radio.counters["gaps"] >= 5
    delays = [arrived - sent for sent, arrived, _ in out]
    assert min(delays) >= 0.010 - 1e-9
    quick = [d for d in delays if d <= 0.060 + 0.005]
    assert len(quick) / len(delays) > 0.9  # most chunks just see the latency
    assert max(delays) >= 0.150  # those caught by a gap wait for its end
    assert max(delays) <= 0.250 + 0.060 + 0.006


def test_same_seed_same_radio():
    assert deliveries(Radio(SPP), 5.0) == deliveries(Radio(SPP), 5.0)


def test_direct_has_no_gaps():
    radio = Radio(RadioSettings())
    assert radio.direct and not any(radio.in_gap(t / 10) for t in range(1000))


@pytest.mark.parametrize(("table", "key"), [
    ({"latency_min_ms": 70.0}, "radio.latency_min_ms"),
    ({"gap_min_ms": 300.0}, "radio.gap_min_ms"),
    ({"gap_every_s": 0.1}, "radio.gap_every_s"),
    ({"kind": "wifi"}, "radio.kind"),
])
def test_bad_radio_settings_name_the_key(table, key):
    with pytest.raises(ConfigErrors) as info:
        parse_options(RadioSettings, table, "radio")
    assert key in str(info.value)


def test_sim_mcu_refuses_a_bad_radio_setting_with_one_line():
    out = subprocess.run([sys.executable, "-m", "trackd", "sim-mcu", "--course", "stationary", "--radio", "spp",
                          "--radio-latency-ms", "80", "20"], capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    assert "radio.latency_min_ms" in out.stderr and "Traceback" not in out.stderr


def test_the_link_rides_out_spp_gaps_without_a_reconnect(tmp_path):
    async def scenario(mcu, link, sink, world):
        await until(lambda: link.state is LinkState.UP, 20)
        await until(lambda: mcu.radio.counters["gaps"] >= 2 and link.state is LinkState.UP, 20)
        assert link.counters()["silences"] >= 1
        assert link.counters()["reconnects"] == 0 and mcu.firmware.sessions == 1
        assert link.counters()["crc_errors"] == 0

    run_link_against_mcu(tmp_path, scenario, radio=RadioSettings(kind="spp", gap_every_s=0.8, seed=2))
