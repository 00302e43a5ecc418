"""The `lstm` policy plugin: loads an exported file, acts like the reference, refuses what does not fit."""

import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import torch

from trackd.config import Config
from trackd.config.settings import parse_options
from trackd.errors import InputError
from trackd.inference.policyfile import load_policy_file, write_policy_file
from trackd.interfaces import PluginContext, Policy
from trackd.model.actions import IDLE_ID, ArmPrimitive, PrimitiveTable
from trackd.model.records import OBSERVATION_FEATURES

from .conftest import observations, tiny_net


@pytest.fixture
def lstm_host(plugin_host, register_plugin):
    from trackd_plugins import lstm_policy

    register_plugin(lstm_policy, "lstm")
    return plugin_host


def make(host, table, **options):
    entry = host.policies().get("lstm")
    parsed = parse_options(entry.options, {k: str(v) if k == "model" else v for k, v in options.items()}, "policies.mobility.options")
    return entry.factory(parsed, PluginContext(config=Config(), primitives=table))


def test_acts_as_argmax_of_full_window_and_idle_until_window_full(lstm_host, exported, primitives):
    path, net = exported
    policy = make(lstm_host, primitives, model=path)
    assert isinstance(policy, Policy) and policy.window == 5
    obs = observations(30)
    actions = [policy.step(o) for o in obs]
    assert actions[:4] == [IDLE_ID] * 4
    windows = torch.as_tensor(np.stack([obs[t - 4 : t + 1] for t in range(4, 30)]))
    with torch.no_grad():
        expected = net(windows).argmax(1).tolist()
    assert actions[4:] == expected


def test_reset_on_mode_switch_answers_idle_until_refilled(lstm_host, exported, primitives):
    path, _ = exported
    policy = make(lstm_host, primitives, model=path)
    obs = observations(12)
    for o in obs[:9]:
        policy.step(o)
    assert policy.last_logits is not None
    policy.reset()
    assert policy.last_logits is None
    assert [policy.step(o) for o in obs[:4]] == [IDLE_ID] * 4
    assert policy.step(obs[4]) != -1 and policy.last_logits is not None


def test_blas_threads_are_bounded_on_the_inference_thread(lstm_host, exported, primitives):
    policy = make(lstm_host, primitives, model=exported[0], threads=1)
    policy.step(observations(1)[0])
    assert policy.thread_control.startswith("threadpoolctl: ")  # what was bounded, for the log


WAVE = ArmPrimitive("wave", (90, 90, 90, 90, 90, 10), 0.5, 1.0)
BOW = ArmPrimitive("bow", (90, 40, 40, 90, 90, 90), 0.8, 1.5)


def biased_policy(tmp_path, table, favourite):
    """A policy on ``table`` whose every answer is class ``favourite`` (its output bias)."""
    net = tiny_net(classes=table.num_classes)
    weights = net.to_weights()
    weights.fc_b[:] = -50.0
    weights.fc_b[favourite] = 50.0
    path = tmp_path / f"biased-{favourite}.npz"
    write_policy_file(path, weights, window=5, mode="mobility", features=OBSERVATION_FEATURES,
                      primitives_fingerprint=table.fingerprint())
    return path


def test_a_plugin_primitive_added_later_leaves_a_trained_policy_working(lstm_host, tmp_path, primitives):
    # Trained on the paper's five; the running table has wave appended (docs/plugins.md's example).
    path = biased_policy(tmp_path, primitives, favourite=13)  # back/none/stop
    running = PrimitiveTable.default()
    running.add(WAVE)
    policy = make(lstm_host, running, model=path)
    actions = [policy.step(o) for o in observations(8)]
    assert actions[4:] == [13] * 4


def test_classes_map_by_name_when_a_new_primitive_renumbers_the_rest(lstm_host, tmp_path):
    trained = PrimitiveTable.default()
    trained.add(WAVE)  # wave is u_a 5 in the policy
    path = biased_policy(tmp_path, trained, favourite=5 * 9 + 4)  # wave, no steer, stop
    running = PrimitiveTable.default()
    running.add(BOW)  # plugin order puts bow first: wave is u_a 6 here
    running.add(WAVE)
    policy = make(lstm_host, running, model=path)
    assert [policy.step(o) for o in observations(8)][4:] == [6 * 9 + 4] * 4


def test_refuses_in_one_line_when_a_primitive_it_uses_is_gone(lstm_host, tmp_path):
    trained = PrimitiveTable.default()
    trained.add(WAVE)
    path = biased_policy(tmp_path, trained, favourite=4)
    with pytest.raises(InputError) as exc:
        make(lstm_host, PrimitiveTable.default(), model=path)
    assert "uses arm primitive 'wave', which the running primitive table" in _one_line(exc)
    assert "install the plugin that adds it, or retrain" in str(exc.value)


def test_refuses_same_size_table_with_other_timings(lstm_host, exported):
    prims = list(PrimitiveTable.default())
    prims[1] = ArmPrimitive("back", prims[1].joints, 1.0, 1.5)
    with pytest.raises(InputError, match="arm primitive 'back' differs from the running table's"):
        make(lstm_host, PrimitiveTable(prims), model=exported[0])


def test_refuses_window_or_mode_other_than_configured(lstm_host, exported, primitives):
    with pytest.raises(InputError, match="m = 5, the config asks for m = 25"):
        make(lstm_host, primitives, model=exported[0], window=25)
    with pytest.raises(InputError, match="trained for mode 'mobility', configured for mode 'manipulation'"):
        make(lstm_host, primitives, model=exported[0], mode="manipulation")


def test_refuses_other_observation_features(lstm_host, tmp_path, primitives):
    path = tmp_path / "p.npz"
    write_policy_file(path, tiny_net().to_weights(), window=5, mode="mobility",
                      features=("yaw", "pitch", "roll", "range"), primitives_fingerprint=primitives.fingerprint())
    with pytest.raises(InputError, match="trained on features"):
        make(lstm_host, primitives, model=path)


def _one_line(exc: pytest.ExceptionInfo) -> str:
    text = str(exc.value)
    assert "\n" not in text
    return text


def test_refuses_missing_truncated_flipped_and_foreign_files(lstm_host, exported, primitives, tmp_path):
    path, _ = exported
    with pytest.raises(InputError) as exc:
        make(lstm_host, primitives, model=tmp_path / "absent.npz")
    assert "no such policy file" in _one_line(exc)

    raw = path.read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(InputError) as exc:
        make(lstm_host, primitives, model=truncated)
    assert "not a readable policy file" in _one_line(exc)

    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"\x00\x01 not a zip at all" * 10)
    with pytest.raises(InputError):
        make(lstm_host, primitives, model=garbage)

    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, weights=np.zeros(3))
    with pytest.raises(InputError, match="not a trackd policy file"):
        make(lstm_host, primitives, model=foreign)


def test_refuses_weights_changed_after_export(lstm_host, exported, primitives, tmp_path):
    path, _ = exported
    with np.load(path) as archive:
        arrays = {k: archive[k].copy() for k in archive.files}
    arrays["fc.b"][0] += 1e-3
    edited = tmp_path / "edited.npz"
    np.savez(edited, **arrays)
    with pytest.raises(InputError, match="content hash mismatch"):
        make(lstm_host, primitives, model=edited)


def test_refuses_a_stored_entry_with_a_flipped_bit(lstm_host, exported, primitives, tmp_path):
    path, _ = exported
    raw = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("fc.w.npy")
    raw[info.header_offset + 30 + len(info.filename) + info.file_size - 3] ^= 0x10
    flipped = tmp_path / "flipped.npz"
    flipped.write_bytes(bytes(raw))
    with pytest.raises(InputError):
        make(lstm_host, primitives, model=flipped)


def test_file_records_schema_and_provenance(exported, primitives):
    pf = load_policy_file(exported[0])
    assert pf.features == OBSERVATION_FEATURES and pf.window == 5 and pf.classes == 45
    assert pf.meta["primitives"] == json.loads(json.dumps(primitives.fingerprint()))
    assert pf.meta["provenance"] == {"test": True}
    assert len(pf.content_sha256) == 64 and len(pf.file_sha256) == 64


def test_model_option_is_required(lstm_host):
    from trackd.errors import ConfigErrors

    entry = lstm_host.policies().get("lstm")
    with pytest.raises(ConfigErrors, match="model: missing"):
        parse_options(entry.options, {}, "policies.mobility.options")


def test_daemon_side_never_imports_torch(exported):
    code = (
        "import sys, numpy as np\n"
        "from trackd.model.actions import PrimitiveTable\n"
        "from trackd.config import Config\n"
        "from trackd.interfaces import PluginContext\n"
        "from trackd_plugins.lstm_policy import LstmOptions, make_lstm\n"
        f"p = make_lstm(LstmOptions(model={str(exported[0])!r}), PluginContext(Config(), PrimitiveTable.default()))\n"
        "for _ in range(6): p.step(np.ones(4))\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-1500:]


@pytest.mark.parametrize("defer", [True, False])
def test_deferred_and_inline_advance_give_the_same_actions(lstm_host, exported, primitives, defer):
    path, net = exported
    policy = make(lstm_host, primitives, model=path, defer_advance=defer)
    obs = observations(20, seed=5)
    got = [policy.step(o) for o in obs]
    policy.close()
    windows = torch.as_tensor(np.stack([obs[t - 4 : t + 1] for t in range(4, 20)]))
    with torch.no_grad():
        assert got[4:] == net(windows).argmax(1).tolist()


def test_a_failing_deferred_advance_surfaces_at_the_next_step(lstm_host, exported, primitives):
    policy = make(lstm_host, primitives, model=exported[0])

    def broken() -> None:
        raise MemoryError("simulated")

    policy._runner.advance = broken
    policy.step(np.ones(4))
    with pytest.raises(MemoryError):
        policy.step(np.ones(4))


def test_refuses_a_hashed_file_with_a_missing_array(lstm_host, exported, primitives, tmp_path):
    from trackd.inference.policyfile import META_KEY, content_hash

    with np.load(exported[0]) as archive:
        arrays = {k: archive[k].copy() for k in archive.files}
    meta = json.loads(arrays.pop(META_KEY).tobytes())
    del arrays["lstm.1.w_hh_t"]
    meta["sha256"] = content_hash(meta, arrays)  # consistent hash, inconsistent content
    arrays[META_KEY] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(tmp_path / "partial.npz", **arrays)
    with pytest.raises(InputError, match="malformed policy file: no array or key 'lstm.1.w_hh_t'"):
        make(lstm_host, primitives, model=tmp_path / "partial.npz")


def test_the_shipped_controllers_load_beside_the_wave_example_primitive(lstm_host):
    from pathlib import Path

    running = PrimitiveTable.default()
    running.add(WAVE)
    shipped = Path(__file__).resolve().parents[2] / "trackd" / "data" / "policies"
    for name, mode in (("mobility", "mobility"), ("manipulation", "manipulation")):
        policy = make(lstm_host, running, model=shipped / f"{name}.npz", mode=mode)
        assert policy.window > 0
        policy.close()
