"""The log header hashes the model file the policy actually loads."""

import hashlib

from trackd.config import parse_config
from trackd.log.header import model_hashes


def test_relative_model_paths_are_hashed_from_the_config_folder(tmp_path, monkeypatch):
    (tmp_path / "policies").mkdir()
    model = tmp_path / "policies" / "m.npz"
    model.write_bytes(b"weights")
    config = parse_config({"policies": {"mobility": {"plugin": "lstm", "options": {"model": "policies/m.npz"}}}}, str(tmp_path / "robot.toml"))
    monkeypatch.chdir("/")  # the daemon's working directory is not the config's
    entry = model_hashes(config)["mobility"]
    assert entry["sha256"] == hashlib.sha256(b"weights").hexdigest()
