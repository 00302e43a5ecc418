"""The controllers shipped in trackd/data/policies/: small, loadable, and they deliver on a course
no demonstration used, under the daemon's own controller in lockstep."""

from __future__ import annotations

from pathlib import Path

import pytest

import trackd
from trackd.config import load_config
from trackd.inference.policyfile import load_policy_file
from trackd.plugins import get_host
from trackd.sim.course_files import load_course
from trackd_reproduction.record import run_policies
from trackd_reproduction.stages import PipelineSettings

CONFIG = Path("etc/trackd-sim-learned.toml")
SHIPPED = Path(trackd.__file__).parent / "data" / "policies"


def test_shipped_policies_are_small_and_match_the_config():
    host = get_host()
    config = load_config(CONFIG, host)
    total = 0
    for mode in ("mobility", "manipulation"):
        path = Path(str(SHIPPED / f"{mode}.npz"))
        total += path.stat().st_size
        pf = load_policy_file(path)
        assert pf.mode == mode
        assert pf.window == PipelineSettings().windows[mode]
        # The config names exactly these files (relative to etc/).
        assert (CONFIG.parent / config.policies[mode].options["model"]).resolve() == path.resolve()
    assert total < 400_000


def test_the_demo_course_was_never_a_demonstration():
    host = get_host()
    config = load_config(CONFIG, host)
    course = config.link.options["course"]
    assert course.startswith("random:")
    s = PipelineSettings()
    demo_seeds = set(s.train_seeds) | set(s.val_seeds)
    assert int(course.split(":")[1]) not in demo_seeds
    assert int(course.split(":")[1]) not in range(s.eval_seed, s.eval_seed + s.eval_courses)
    from trackd_reproduction.corrections import correction_seeds, selection_seeds

    assert int(course.split(":")[1]) not in set(correction_seeds(s)) | set(selection_seeds(s))


@pytest.mark.timeout(60)
def test_shipped_configuration_delivers_on_an_unseen_course():
    host = get_host()
    config = load_config(CONFIG, host)
    spec = config.link.options["course"]
    result = run_policies(load_course(spec), int(config.link.options["seed"]), config, host=host)
    assert result.outcome == "delivered", result.reason
    assert set(result.sources) == {"policy"}
