"""A policy file whose hash is right but whose values no trained policy has is refused at load."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from trackd.config import Config
from trackd.config.settings import parse_options
from trackd.errors import InputError
from trackd.inference.policyfile import META_KEY, content_hash, load_policy_file
from trackd.interfaces import PluginContext

from .conftest import observations

SHIPPED = Path(__file__).resolve().parents[2] / "trackd" / "data" / "policies"


def resign(src: Path, dst: Path, edit) -> Path:
    """Edit a file's arrays and meta, then re-sign it so the hash check passes."""
    with np.load(src, allow_pickle=False) as archive:
        arrays = {k: archive[k].copy() for k in archive.files}
    meta = json.loads(arrays.pop(META_KEY).tobytes())
    edit(arrays, meta)
    meta["sha256"] = content_hash(meta, arrays)
    arrays[META_KEY] = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)
    np.savez(dst, **arrays)
    return dst


def make_lstm(path, primitives):
    from trackd_plugins.lstm_policy import LstmOptions, make_lstm

    options = parse_options(LstmOptions, {"model": str(path)}, "policies.mobility.options")
    return make_lstm(options, PluginContext(config=Config(), primitives=primitives))


def huge_weight(arrays, meta):
    arrays["lstm.0.w_ih_t"][0, :] = 1e30


def huge_logits(arrays, meta):
    arrays["fc.w"][:] = 3e38


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (huge_weight, "array 'lstm.0.w_ih_t' holds 1e+30, outside [-1000, 1000]"),
        (huge_logits, "array 'fc.w' holds 3e+38, outside [-1000, 1000]"),
        (lambda a, m: a["norm.std"].__setitem__(0, 1e-9), "array 'norm.std' holds 1e-09, outside [1e-06, 100000]"),
        (lambda a, m: a["norm.fill"].__setitem__(3, 1e9), "array 'norm.fill' holds 1e+09"),
        (lambda a, m: m["spec"].__setitem__("layers", 3), "spec layers = 3, the weights have 2"),
        (lambda a, m: m["spec"].__setitem__("window", 10**9), "spec window = 1000000000, expected 1..10000"),
        (lambda a, m: a.__setitem__("lstm.2.b_ih", np.zeros(3, np.float32)), "unexpected array 'lstm.2.b_ih'"),
    ],
)
def test_a_resigned_unfit_file_is_refused_by_the_plugin_factory_in_one_line(tmp_path, primitives, edit, expected):
    path = resign(SHIPPED / "mobility.npz", tmp_path / "bad.npz", edit)
    with pytest.raises(InputError) as exc:
        make_lstm(path, primitives)
    text = str(exc.value)
    assert "\n" not in text
    assert text.startswith(f"{path}: ") and expected in text
    assert text.endswith("re-export it with `trackd learn export` or retrain")


def test_logits_that_overflow_within_the_bounds_are_caught_by_the_probe(tmp_path, primitives, monkeypatch):
    import trackd.inference.sliding as sliding

    monkeypatch.setattr(sliding, "WEIGHT_LIMIT", float("inf"))  # only the probe stands in the way now
    path = resign(SHIPPED / "mobility.npz", tmp_path / "inf.npz", huge_logits)
    with pytest.raises(InputError) as exc:
        make_lstm(path, primitives)
    text = str(exc.value)
    assert text.startswith(f"{path}: unfit policy file: its logits are not finite for the probe observation zeros (")
    assert text.endswith(" of 14 probes); re-export it with `trackd learn export` or retrain") and "\n" not in text


def test_a_tick_whose_logits_are_not_finite_raises_instead_of_acting(exported, primitives):
    policy = make_lstm(exported[0], primitives)
    policy._runner._fc_b[:] = np.nan  # damage after the load-time checks: only the tick can see it
    obs = observations(5)
    for o in obs[:4]:
        policy.step(o)
    with pytest.raises(FloatingPointError, match=r"45 of 45 logits are not finite at this tick; the policy is unfit"):
        policy.step(obs[4])
    policy.close()


def test_the_shipped_and_freshly_exported_files_pass(exported):
    for path in (SHIPPED / "mobility.npz", SHIPPED / "manipulation.npz", exported[0]):
        assert load_policy_file(path).classes == 45



def test_config_check_refuses_the_file_naming_the_config_key(tmp_path):
    model = resign(SHIPPED / "mobility.npz", tmp_path / "huge.npz", huge_weight)
    config = tmp_path / "trackd.toml"
    config.write_text(
        '[daemon]\nruntime_dir = "run"\nstate_dir = "state"\n[link]\ntransport = "sim"\n'
        '[control]\nsocket = "run/ctl.sock"\ngroup = ""\n'
        '[policies.mobility]\nplugin = "lstm"\n[policies.mobility.options]\nmodel = "huge.npz"\n'
    )
    trackd = str(Path(sys.executable).parent / "trackd")
    out = subprocess.run([trackd, "config", "check", str(config)], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 2
    assert out.stderr.splitlines() == [
        f"trackd: error: {config}: policies.mobility.options.model: {model}: unfit policy file: "
        "array 'lstm.0.w_ih_t' holds 1e+30, outside [-1000, 1000] (no trained policy has such values); "
        "re-export it with `trackd learn export` or retrain"
    ]
