"""The simulated robot's IMU, ``[link.options.imu]``: the paper's MPU-6050, whose yaw drifts, or a
BNO055, whose compass heading holds; every kind of run (lockstep, recording, the sim transport)
reads the one the config names."""

from __future__ import annotations

import statistics

import pytest

from trackd.config import Config, LinkSection, load_config
from trackd.config.settings import ConfigErrors
from trackd.model.records import ImuSample
from trackd.sim.course import Course
from trackd.sim.sensors import ImuSettings
from trackd.sim.session import run_course, sim_config, world_imu


def _still_yaws(settings: ImuSettings, seconds: float = 600.0, hz: float = 30.0) -> list[float]:
    imu = settings.model(seed=4)
    yaws = []
    for _ in range(int(seconds * hz)):
        imu.advance(1 / hz)
        reading = imu.read(0.0, 0.0, 0.0)
        if reading is not None:
            yaws.append(reading[0])
    return yaws


def test_a_bno055_heading_holds_where_an_mpu6050_yaw_drifts():
    mpu, bno = _still_yaws(ImuSettings()), _still_yaws(ImuSettings(kind="bno055"))
    # Ten minutes standing still: the MPU-6050's yaw has drifted some 6° (0.01 °/s, plus its walk).
    assert statistics.fmean(mpu[-300:]) - statistics.fmean(mpu[:300]) > 3.0
    # The BNO055's is where it started, within its white noise (0.2°).
    assert abs(statistics.fmean(bno[-300:]) - statistics.fmean(bno[:300])) < 0.1
    assert 0.1 < statistics.pstdev(bno) < 0.3


def test_a_part_s_own_yaw_errors_replace_the_kind_s():
    model = ImuSettings(kind="bno055", yaw_drift_deg_per_s=-0.004).model(seed=1)
    assert (model.yaw_drift_deg_per_s, model.yaw_walk_deg) == (-0.004, 0.0)
    default = ImuSettings().model(seed=1)
    assert (default.yaw_drift_deg_per_s, default.yaw_walk_deg) == (0.01, 0.01)


def _standing(imu: dict | None, host) -> list[float]:
    """The yaw the host received on a robot standing (policy idle) for ten minutes."""
    options: dict = {"course": "paper-demo"} if imu is None else {"course": "paper-demo", "imu": imu}
    config = sim_config(Config(link=LinkSection(transport="sim", options=options)), policy="idle")
    course = Course("still", length_m=12.0, time_limit_s=600.0)
    yaws: list[float] = []
    run_course(course, 5, config, host=host,
               emit=lambda r: yaws.append(r.yaw_deg) if isinstance(r, ImuSample) else None)
    return yaws


def test_a_lockstep_run_reads_the_imu_its_config_names(sim_host):
    drifted = _standing(None, sim_host)
    held = _standing({"kind": "bno055"}, sim_host)
    assert len(drifted) > 15000 and len(held) > 15000
    assert statistics.fmean(drifted[-300:]) - statistics.fmean(drifted[:300]) > 3.0
    assert abs(statistics.fmean(held[-300:]) - statistics.fmean(held[:300])) < 0.1
    assert _standing({"kind": "mpu6050"}, sim_host) == drifted  # the default is the MPU-6050


def test_the_sim_transport_builds_its_world_with_the_configured_imu(tmp_path):
    from trackd.plugins import get_host
    from trackd_plugins.sim_link import SimLinkOptions

    path = tmp_path / "bno.toml"
    path.write_text('[link]\ntransport = "sim"\n[link.options.imu]\nkind = "bno055"\nyaw_walk_deg = 0.002\n')
    config = load_config(path, get_host())
    assert world_imu(config) == ImuSettings(kind="bno055", yaw_walk_deg=0.002)
    from trackd.config.settings import parse_options
    from trackd.sim.mcu.world import make_world

    options = parse_options(SimLinkOptions, config.link.options, "link.options", str(path))
    assert options is not None and options.imu == ImuSettings(kind="bno055", yaw_walk_deg=0.002)
    world = make_world(options.course, options.seed, imu=options.imu)
    assert (world.imu.yaw_drift_deg_per_s, world.imu.yaw_walk_deg) == (0.0, 0.002)  # type: ignore[attr-defined]


@pytest.mark.parametrize(("table", "message"), [
    ('kind = "bno05"', "link.options.imu.kind: expected one of 'mpu6050', 'bno055', got 'bno05'"),
    ("yaw_walk = 0.1", "link.options.imu.yaw_walk: unknown key; expected one of: kind, yaw_drift_deg_per_s, yaw_walk_deg"),
    ("yaw_walk_deg = -1", "link.options.imu.yaw_walk_deg"),
])
def test_a_bad_imu_table_is_one_line_naming_its_key(tmp_path, table, message):
    from trackd.plugins import get_host

    path = tmp_path / "bad.toml"
    path.write_text(f'[link]\ntransport = "sim"\n[link.options.imu]\n{table}\n')
    with pytest.raises(ConfigErrors) as caught:
        load_config(path, get_host())
    lines = str(caught.value).splitlines()
    assert len(lines) == 1 and message in lines[0] and str(path) in lines[0]
