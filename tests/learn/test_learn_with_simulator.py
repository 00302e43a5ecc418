"""From the scripted expert's demonstrations to an LSTM policy driving the simulator in lockstep."""

import json
from pathlib import Path

import pytest

from trackd.cli import main

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(120)
def test_record_train_export_and_drive(tmp_path, capsys):
    demos = tmp_path / "demos"
    assert main(["sim", "record", "--course", "paper-demo", "--runs", "2", "-o", str(demos)]) == 0
    logs = sorted(str(p) for p in demos.iterdir())
    policy = tmp_path / "mobility.npz"
    code = main(["learn", "train", *logs, "--mode", "mobility", "--hidden", "8", "--steps", "5", "--threads", "1",
                 "--no-progress", "-o", str(policy)])
    assert code == 0
    config = (ROOT / "etc" / "trackd-sim.toml").read_text()
    config = config.replace('[policies.mobility]\nplugin = "idle"',
                            f'[policies.mobility]\nplugin = "lstm"\noptions = {{ model = "{policy}", mode = "mobility" }}')
    config = config.replace('source = "expert"', 'source = ""')  # nobody teleoperates: the policy drives
    assert 'plugin = "lstm"' in config
    (tmp_path / "eval.toml").write_text(config)
    capsys.readouterr()
    assert main(["sim", "eval", "--config", str(tmp_path / "eval.toml"), "-n", "1", "--course", "paper-demo", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    run = report["runs"][0]
    assert run["sources"].get("policy", 0) > 0 and "teleop" not in run["sources"]
