"""Gymnasium stays in trackd.gym: no robot code path, and no other simulator path, imports it,
and the environment's ``gym`` policy exists only on the environment's own plugin host."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from trackd.gym import DeliveryEnv
from trackd.plugins import PluginHost

ROOT = Path(__file__).resolve().parents[2]


def test_the_daemon_the_cli_and_the_simulator_never_import_gymnasium() -> None:
    probe = (
        "import sys\n"
        "import trackd.cli, trackd.cli.run, trackd.cli.sim, trackd.runtime.daemon, trackd.cli.trackctl\n"
        "import trackd.sim.session, trackd.sim.evaluate, trackd.testing\n"
        "import trackd_plugins.lstm_policy, trackd_plugins.delivery, trackd_plugins.expert\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'gymnasium' or m.startswith('trackd.gym')))\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_the_gym_policy_is_only_the_environments() -> None:
    env = DeliveryEnv()
    assert "gym" in env._host.policies().names()
    assert "gym" not in PluginHost().policies().names()


def test_without_gymnasium_the_import_says_which_extra_to_install() -> None:
    probe = (
        "import sys\n"
        "sys.modules['gymnasium'] = None  # as if the gym extra were not installed\n"
        "try:\n"
        "    import trackd.gym\n"
        "except ModuleNotFoundError as exc:\n"
        "    print(exc)\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.stdout.strip() == "trackd.gym needs Gymnasium: pip install 'trackd[gym]'"
