"""The proof of ``trackd log export --format lerobot``: LeRobot's own ``LeRobotDataset`` loads the
export, and every frame it gives is the tick ``trackd log cat`` prints; the stats it would compute
from those frames are the ones in meta/stats.json.

LeRobot lives in an environment of its own (docs/lerobot.md says how it is made: lerobot 0.4.4
asks for an older torch than this project pins, so it is installed beside it, not into it):
``$TRACKD_LEROBOT_PYTHON``, else ``.venv-lerobot/bin/python`` at the repository's root. Without
it this test is skipped, saying so.
"""

import json
import math
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from trackd.cli import main
from trackd.log.header import make_header
from trackd.log.lerobot_export import FEATURES
from trackd.log.writer import LogWriter
from trackd.model.actions import Action
from trackd.model.records import Tick

from .records_for_tests import a_demo_run, a_run, one_of_each

REPO = Path(__file__).resolve().parents[2]
LOADER = Path(__file__).resolve().parent / "lerobot_env" / "load_with_lerobot.py"
LEROBOT_PYTHON = Path(os.environ.get("TRACKD_LEROBOT_PYTHON") or REPO / ".venv-lerobot" / "bin" / "python")
CHECKED_VERSION = "0.4.4"

pytestmark = pytest.mark.skipif(
    not LEROBOT_PYTHON.exists(),
    reason=f"no LeRobot environment at {LEROBOT_PYTHON} (set TRACKD_LEROBOT_PYTHON, or make it as docs/lerobot.md says)")


def write(path, records):
    with LogWriter(path, make_header(None)) as writer:
        for record in records:
            writer.write(record)
    return path


def with_lerobot(tmp_path, root):
    env = {**os.environ, "HF_HOME": str(tmp_path / "hf"), "HF_HUB_OFFLINE": "1", "PYTHONPATH": ""}
    done = subprocess.run([str(LEROBOT_PYTHON), str(LOADER), str(root)], capture_output=True, text=True,
                          env=env, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout)


def f32(x):
    return float(np.float32(x))


def same_f32(stored, logged):
    if logged is None:  # NaN in the log, null in log cat and in what LeRobot gives (as JSON)
        return stored is None
    return stored == f32(logged)


@pytest.fixture(scope="module")
def loaded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lerobot")
    # A drop-out of the sonar (NaN distance) in a run of its own, beside the demo and the awkward values.
    dropout = [Tick(0.1 * i, i, "mobility", [0.0, 0.0, 0.0, math.nan if i % 4 == 1 else 50.0], [0.0] * 4,
                    None, 4, "teleop") for i in range(12)]
    runs = [write(tmp / "demo.tdlog", a_demo_run(30.0)), write(tmp / "plain.tdlog", a_run(25)),
            write(tmp / "awkward.tdlog", one_of_each()), write(tmp / "dropout.tdlog", dropout)]
    root = tmp / "ds"
    assert main(["log", "export", "--format", "lerobot", *map(str, runs), "-o", str(root)]) == 0
    return runs, root, with_lerobot(tmp, root)


def test_lerobot_loads_the_export(loaded):
    runs, root, seen = loaded
    assert seen["lerobot"] == CHECKED_VERSION  # the version docs/lerobot.md names
    info = json.loads((root / "meta/info.json").read_text())
    assert (seen["fps"], seen["robot_type"]) == (10, "trackd")
    assert (seen["total_episodes"], seen["total_frames"]) == (4, info["total_frames"]) and len(seen["frames"]) == info["total_frames"]
    assert seen["tasks"] == ["mobility", "manipulation"] and seen["task_indices"] == [0, 1]
    # The policy's input and output, and nothing else, as LeRobot's policies take features.
    assert seen["policy_features"] == {"observation.state": ["STATE", [4]], "action": ["ACTION", [4]]}
    # A chunk of actions past the last frame is padded, not read from the next episode.
    assert seen["last_chunk"]["action_is_pad"] == [False, True, True]
    assert seen["batch_shapes"]["observation.state"] == [8, 4] and seen["batch_shapes"]["action"] == [8, 4]


def test_every_frame_lerobot_gives_is_the_tick_log_cat_prints(loaded, capsys):
    runs, _, seen = loaded
    logged = []
    for episode, path in enumerate(runs):
        assert main(["log", "cat", "--type", "tick", str(path)]) == 0
        logged += [(episode, json.loads(line)) for line in capsys.readouterr().out.splitlines()]
    assert len(seen["frames"]) == len(logged)
    origin = {}
    for index, (frame, (episode, tick)) in enumerate(zip(seen["frames"], logged)):
        origin.setdefault(episode, (index, tick["t"]))
        assert (frame["episode_index"], frame["index"], frame["frame_index"]) == (episode, index, index - origin[episode][0])
        assert all(same_f32(s, v) for s, v in zip(frame["observation.state"], tick["obs"], strict=True)), (index, frame, tick)
        action = Action.from_id(tick["applied"])
        assert frame["action"] == [tick["applied"], *action.motors(), action.arm]
        assert frame["task"] == tick["mode"]
        assert frame["trackd.tick"] == tick["tick"] and frame["trackd.source"] == tick["source"]
        assert frame["trackd.proposed"] == (-1 if tick["proposed"] is None else tick["proposed"])
        assert frame["trackd.t"] == f32(tick["t"])  # LeRobot's torch transform makes every float a float32
        assert all(same_f32(s, v) for s, v in zip(frame["trackd.obs_age_s"], tick["obs_age_s"], strict=True))
        assert frame["trackd.health"] == ",".join(tick["health"])
        assert frame["timestamp"] == f32(tick["t"] - origin[episode][1])


def test_the_stats_are_what_lerobot_computes_from_the_frames(loaded):
    _, _, seen = loaded
    written, computed = seen["stats"], seen["computed_stats"]
    numeric = {k for k, ft in FEATURES.items() if ft["dtype"] != "string"}
    assert set(written) == set(computed) == numeric
    for key in numeric:
        assert set(written[key]) == set(computed[key]), key
        for name, value in computed[key].items():
            if name == "count":  # trackd's is the frames; LeRobot's here, per column, the finite values
                assert written[key][name] == [seen["total_frames"]]
                continue
            # float32 columns: LeRobot sums a 2-D batch, trackd one column at a time (rounding apart)
            assert written[key][name] == pytest.approx(value, rel=1e-5, abs=1e-6), (key, name)
