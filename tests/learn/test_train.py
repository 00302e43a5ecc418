"""Training is seeded, deterministic, resumable, stops early, learns, and transfers."""

import numpy as np
import pytest
import torch

from trackd.errors import InputError
from trackd.inference.policyfile import load_policy_file
from trackd.learn.dataset import build_windows
from trackd.learn.export import export_policy, load_init_weights
from trackd.learn.report import format_report
from trackd.learn.train import TrainSettings, check_bf16, load_checkpoint, net_from_checkpoint, train
from trackd.learn.transfer import compare_transfer
from trackd.model.actions import PrimitiveTable

from .conftest import make_run

SMALL = dict(hidden=16, batch=32, val_every=10, patience=100, lr=1e-2, threads=1)  # tiny and quick: tests only


def sets(n_runs=3, n=80, window=4):
    runs = [make_run(f"r{i}", seed=i, n=n) for i in range(n_runs)]
    ws = build_windows(runs, mode="mobility", window=window, classes=45)
    return ws.subset(list(range(n_runs - 1))), ws.subset([n_runs - 1])


def params(net):
    return torch.cat([p.detach().flatten() for p in net.parameters()])


def test_same_seed_same_weights_and_it_learns():
    tr, va = sets()
    a = train(tr, va, TrainSettings(steps=150, **SMALL))
    b = train(tr, va, TrainSettings(steps=150, **SMALL))
    assert torch.equal(params(a.net), params(b.net))
    assert a.report["train"]["accuracy"] > 0.7 and a.report["val"]["accuracy"] > 0.6
    c = train(tr, va, TrainSettings(steps=20, seed=1, **SMALL))
    assert not torch.equal(params(c.net)[:50], params(train(tr, va, TrainSettings(steps=20, **SMALL)).net)[:50])


def test_resumed_training_equals_uninterrupted(tmp_path):
    tr, va = sets()
    whole = train(tr, va, TrainSettings(steps=40, **SMALL))
    ckpt = tmp_path / "c.pt"
    train(tr, va, TrainSettings(steps=20, checkpoint=str(ckpt), checkpoint_every=10, **SMALL))
    assert load_checkpoint(ckpt)["state"]["step"] == 20
    resumed = train(tr, va, TrainSettings(steps=40, checkpoint=str(ckpt), **SMALL), resume=True)
    assert torch.equal(params(whole.net), params(resumed.net))
    assert [h["loss"] for h in resumed.history] == [h["loss"] for h in whole.history]


def test_early_stopping_keeps_the_best_validation_weights():
    tr, va = sets()
    result = train(tr, va, TrainSettings(steps=2000, hidden=16, batch=32, val_every=5, patience=2, lr=1e-2, threads=1))
    assert result.report["stopped"].startswith("early") and result.report["steps"] < 2000
    best = max(h["val_accuracy"] for h in result.history if "val_accuracy" in h)
    assert result.report["val"]["accuracy"] == pytest.approx(best)


def test_report_has_per_class_recall_and_confusion():
    tr, va = sets()
    result = train(tr, va, TrainSettings(steps=30, **SMALL))
    val = result.report["val"]
    assert set(val["recall"]) <= set(val["classes"]) and 4 in val["classes"]
    assert np.asarray(val["confusion"]).sum() == val["samples"] == len(va)
    text = format_report(result.report, PrimitiveTable.default())
    assert "per-class recall" in text and "4:middle/none/stop" in text and "confusion" in text


def test_single_run_trains_without_validation():
    runs = [make_run("only", n=60)]
    ws = build_windows(runs, mode="mobility", window=4, classes=45)
    result = train(ws, None, TrainSettings(steps=15, **SMALL))
    assert result.report["steps"] == 15 and "val" not in result.report


def test_no_windows_in_the_mode_is_a_clear_error():
    runs = [make_run("m", n=30)]
    ws = build_windows(runs, mode="manipulation", window=4, classes=45)
    with pytest.raises(InputError, match="no manipulation training windows"):
        train(ws, None, TrainSettings(steps=5, **SMALL))


def test_export_then_plugin_acts_like_the_trained_net(tmp_path):
    tr, va = sets()
    result = train(tr, va, TrainSettings(steps=30, **SMALL))
    table = PrimitiveTable.default()
    export_policy(result.net, tmp_path / "p.npz", mode="mobility", primitives=table, provenance={"steps": 30})
    from trackd_plugins.lstm_policy import LstmPolicy

    policy = LstmPolicy(load_policy_file(tmp_path / "p.npz"), defer_advance=False)
    obs = va.x[0].tolist() + [w[-1].tolist() for w in va.x[1:20]]
    acts = [policy.step(np.asarray(o)) for o in obs]
    windows = torch.as_tensor(np.stack([np.asarray(obs[t - 3 : t + 1], np.float32) for t in range(3, len(obs))]))
    with torch.no_grad():
        assert acts[3:] == result.net(windows).argmax(1).tolist()


def test_transfer_restores_lstm_and_reinitialises_the_head(tmp_path):
    tr, va = sets()
    source = train(tr, va, TrainSettings(steps=60, **SMALL))
    export_policy(source.net, tmp_path / "src.npz", mode="mobility", primitives=PrimitiveTable.default())
    init = load_init_weights(tmp_path / "src.npz")
    from trackd.learn.train import build_net

    net = build_net(tr, TrainSettings(seed=7, **SMALL), init)
    assert torch.equal(net.lstm.weight_hh_l1, source.net.lstm.weight_hh_l1)
    assert not torch.equal(net.fc.weight, source.net.fc.weight)
    comparison = compare_transfer(tr, va, TrainSettings(steps=300, **SMALL), init, target_accuracy=0.6)
    steps = comparison["steps"]
    assert steps["transfer"] is not None and steps["scratch"] is not None
    assert steps["transfer"] <= steps["scratch"]
    with pytest.raises(InputError, match="--init-from"):
        build_net(tr, TrainSettings(hidden=8), init)


def test_checkpoint_round_trip_and_damaged_checkpoint(tmp_path):
    tr, va = sets()
    train(tr, va, TrainSettings(steps=10, checkpoint=str(tmp_path / "c.pt"), **SMALL))
    assert net_from_checkpoint(tmp_path / "c.pt").spec.hidden == 16
    (tmp_path / "bad.pt").write_bytes(b"\x00" * 64)
    with pytest.raises(InputError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "bad.pt")


def test_bf16_autocast_trains_fp32_weights_deterministically():
    tr, va = sets()
    try:
        check_bf16(torch.device("cpu"))
    except InputError as exc:  # a CPU whose oneDNN has no bf16 LSTM: one line, before any step
        assert str(exc).startswith("--bf16: this machine cannot run an LSTM in bf16 (") and "\n" not in str(exc)
        with pytest.raises(InputError, match="train without --bf16"):
            train(tr, va, TrainSettings(steps=20, bf16=True, **SMALL))
        return
    a = train(tr, va, TrainSettings(steps=20, bf16=True, **SMALL))
    b = train(tr, va, TrainSettings(steps=20, bf16=True, **SMALL))
    assert torch.equal(params(a.net), params(b.net)) and params(a.net).dtype == torch.float32
    assert not torch.equal(params(a.net), params(train(tr, va, TrainSettings(steps=20, **SMALL)).net))


def test_cosine_schedule_is_applied_and_deterministic():
    tr, va = sets()
    cosine = train(tr, va, TrainSettings(steps=40, schedule="cosine", **SMALL))
    again = train(tr, va, TrainSettings(steps=40, schedule="cosine", **SMALL))
    constant = train(tr, va, TrainSettings(steps=40, **SMALL))
    assert torch.equal(params(cosine.net), params(again.net))
    assert not torch.equal(params(cosine.net), params(constant.net))
    assert cosine.report["settings"]["schedule"] == "cosine"


def test_class_weight_power_between_balanced_and_plain():
    tr, va = sets()
    plain = train(tr, va, TrainSettings(steps=30, class_weighted=False, **SMALL))
    zero = train(tr, va, TrainSettings(steps=30, class_weight_power=0.0, **SMALL))
    assert torch.equal(params(plain.net), params(zero.net))  # power 0 is plain cross-entropy
    half = train(tr, va, TrainSettings(steps=30, class_weight_power=0.5, **SMALL))
    full = train(tr, va, TrainSettings(steps=30, class_weight_power=1.0, **SMALL))
    assert not torch.equal(params(half.net), params(full.net)) and not torch.equal(params(half.net), params(zero.net))


def test_bad_schedule_or_power_is_a_clear_error():
    tr, va = sets()
    with pytest.raises(InputError, match="schedule must be one of constant, cosine"):
        train(tr, va, TrainSettings(steps=2, schedule="linear", **SMALL))
    with pytest.raises(InputError, match="class weight power must be in 0..1"):
        train(tr, va, TrainSettings(steps=2, class_weight_power=2.0, **SMALL))


def test_gradient_norms_are_recorded_and_only_larger_ones_are_clipped(monkeypatch):
    tr, va = sets()
    free = train(tr, va, TrainSettings(steps=30, clip_grad_norm=None, **SMALL))
    norms = [h["grad_norm"] for h in free.history]
    assert len(norms) == 30 and all(n > 0 for n in norms)
    above = train(tr, va, TrainSettings(steps=30, clip_grad_norm=max(norms) * 1.01, **SMALL))
    assert torch.equal(params(free.net), params(above.net))  # no step was over the limit: nothing changes

    limit = float(np.median(norms))
    applied = []
    step = torch.optim.Adam.step

    def recording_step(self, *args, **kwargs):
        grads = [p.grad for group in self.param_groups for p in group["params"] if p.grad is not None]
        applied.append(float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))))
        return step(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.Adam, "step", recording_step)
    clipped = train(tr, va, TrainSettings(steps=30, clip_grad_norm=limit, **SMALL))
    assert max(applied) <= limit * (1 + 1e-4)
    recorded = [h["grad_norm"] for h in clipped.history]
    assert any(n > limit for n in recorded)  # the history keeps the norm before clipping
    assert [min(n, limit) for n in recorded] == pytest.approx(applied, rel=1e-4)
    assert not torch.equal(params(free.net), params(clipped.net))


def test_bad_clipping_norm_is_a_clear_error():
    tr, va = sets()
    for bad in (0.0, -1.0):
        with pytest.raises(InputError, match="gradient clipping norm must be > 0"):
            train(tr, va, TrainSettings(steps=2, clip_grad_norm=bad, **SMALL))


def _first_training_batch(monkeypatch, settings):
    from trackd.learn.model import PolicyNet

    seen = []
    forward = PolicyNet.forward

    def recording_forward(self, x):
        if self.training and not seen:
            seen.append(x.detach().clone())
        return forward(self, x)

    monkeypatch.setattr(PolicyNet, "forward", recording_forward)
    tr, va = sets()
    result = train(tr, va, settings)
    monkeypatch.setattr(PolicyNet, "forward", forward)
    return seen[0], result


def test_observation_noise_adds_the_asked_share_of_each_features_spread(monkeypatch):
    clean, plain = _first_training_batch(monkeypatch, TrainSettings(steps=20, **SMALL))
    noisy, augmented = _first_training_batch(monkeypatch, TrainSettings(steps=20, obs_noise=0.5, **SMALL))
    std = augmented.net.norm_std
    ratio = ((noisy - clean) / std).reshape(-1, clean.shape[-1]).std(dim=0)
    assert torch.all((ratio > 0.35) & (ratio < 0.65)), ratio  # 0.5 standard deviations, feature by feature
    assert augmented.report["settings"]["obs_noise"] == 0.5
    assert not torch.equal(params(plain.net), params(augmented.net))
    _, again = _first_training_batch(monkeypatch, TrainSettings(steps=20, obs_noise=0.5, **SMALL))
    assert torch.equal(params(augmented.net), params(again.net))  # drawn from the seeded batch generator


def test_no_observation_noise_trains_exactly_as_before():
    tr, va = sets()
    default = train(tr, va, TrainSettings(steps=20, **SMALL))
    zero = train(tr, va, TrainSettings(steps=20, obs_noise=0.0, **SMALL))
    assert torch.equal(params(default.net), params(zero.net))


def test_bad_observation_noise_is_a_clear_error():
    tr, va = sets()
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(InputError, match="observation noise must be >= 0 standard deviations"):
            train(tr, va, TrainSettings(steps=2, obs_noise=bad, **SMALL))
