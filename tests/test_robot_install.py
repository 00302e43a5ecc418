"""A robot's install has no torch and no scipy, and still runs the shipped LSTM controllers."""

import importlib.metadata
import subprocess
import sys
from pathlib import Path

import pytest
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]

#: Run a trackd command in a process where the training/plotting/test extras cannot be imported,
#: as on a robot installed with `pip install trackd` (plus ps4, which the sim does not use).
WITHOUT_EXTRAS = (
    "import sys\n"
    "for name in ('torch', 'scipy', 'matplotlib'):\n"
    "    sys.modules[name] = None  # import raises ModuleNotFoundError, as when not installed\n"
    "from trackd.cli import main\n"
    "code = main(sys.argv[1:])\n"
    "assert 'torch' not in sys.modules or sys.modules['torch'] is None\n"
    "sys.exit(code)\n"
)


def run_without_extras(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", WITHOUT_EXTRAS, *args], cwd=cwd, capture_output=True, text=True, timeout=120
    )


def test_the_base_requirements_have_no_torch_and_no_scipy():
    base = [Requirement(r) for r in importlib.metadata.requires("trackd") or []]
    unconditional = {r.name for r in base if r.marker is None or not str(r.marker).startswith("extra")}
    assert "torch" not in unconditional and "scipy" not in unconditional
    extras = {r.name: str(r.marker) for r in base if r.marker is not None and "extra" in str(r.marker)}
    assert 'extra == "learn"' in extras["torch"]


@pytest.mark.slow
def test_the_daemon_drives_the_shipped_controllers_without_torch(tmp_path):
    (tmp_path / "etc").mkdir()
    config = (ROOT / "etc" / "trackd-sim-learned.toml").read_text()
    config = config.replace('"../trackd/data/policies/', f'"{ROOT}/trackd/data/policies/')
    (tmp_path / "etc" / "learned.toml").write_text(config)
    out = run_without_extras("run", "--config", "etc/learned.toml", "--duration", "4", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert '"trackd ready"' in out.stderr or "trackd ready" in out.stderr
    assert "Traceback" not in out.stderr
    log = list((tmp_path / "runs" / "logs").glob("*.tdlog"))
    assert log and log[0].stat().st_size > 0


def test_a_training_command_without_torch_says_which_extra_to_install(tmp_path):
    (tmp_path / "x.tdlog").write_bytes(b"")
    out = run_without_extras("learn", "train", "--help", cwd=tmp_path)
    # --help must work without torch; a real training run must say what to install.
    assert out.returncode == 0, out.stderr
    out = run_without_extras("learn", "train", str(tmp_path / "x.tdlog"), "--out", str(tmp_path / "m.npz"), cwd=tmp_path)
    assert out.returncode == 2, out.stderr[-2000:]
    assert "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines() == [
        "trackd: error: this command needs torch, which this install lacks: pip install 'trackd[learn]'"
    ]


def test_the_mcap_writer_is_an_extra_and_an_export_without_it_says_so(tmp_path):
    base = [Requirement(r) for r in importlib.metadata.requires("trackd") or []]
    unconditional = {r.name for r in base if r.marker is None or "extra" not in str(r.marker)}
    assert "mcap" not in unconditional
    assert any(r.name == "mcap" and 'extra == "mcap"' in str(r.marker) for r in base)
    script = WITHOUT_EXTRAS.replace("'matplotlib')", "'matplotlib', 'mcap')")
    from trackd.log.header import make_header
    from trackd.log.writer import LogWriter

    run = tmp_path / "run.tdlog"
    with LogWriter(run, make_header(None)):
        pass
    out = subprocess.run([sys.executable, "-c", script, "log", "export", "--format", "mcap", str(run),
                          "-o", str(tmp_path / "run.mcap")], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr[-2000:]
    assert out.stderr.strip().splitlines() == [
        "trackd: error: this command needs mcap, which this install lacks: pip install 'trackd[mcap]'"
    ]
    assert not (tmp_path / "run.mcap").exists()


def test_pyserial_is_declared_and_no_requirement_has_a_marker_that_never_matches():
    base = [Requirement(r) for r in importlib.metadata.requires("trackd") or []]
    assert "pyserial" in {r.name for r in base if r.marker is None}
    # requires-python is >= 3.11: a python_version < '3.11' marker could never be true
    assert not [str(r) for r in base if r.marker is not None and "python_version" in str(r.marker)]
