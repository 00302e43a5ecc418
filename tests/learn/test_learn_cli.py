"""`trackd learn ...` end to end on tiny logged runs: dataset, edit, train, transfer, export, plot."""

import json
import os
import subprocess
import sys

import pytest

from trackd.cli import main
from trackd.inference.policyfile import load_policy_file
from trackd.learn.dataset import read_run

from .conftest import demo_records, write_log

TINY = ["--window", "4", "--hidden", "12", "--batch", "32", "--lr", "1e-2", "--threads", "1", "--no-progress"]


@pytest.fixture
def logs(tmp_path):
    return [str(write_log(tmp_path / f"run{i}.tlog", sorted(demo_records(60, seed=i), key=lambda r: r.t))) for i in range(3)]


def test_dataset_command(logs, tmp_path, capsys):
    assert main(["learn", "dataset", *logs, "--window", "4", "-o", str(tmp_path / "d.npz")]) == 0
    out = capsys.readouterr().out
    assert "171 mobility windows of m = 4 from 3 runs" in out and "4:middle/none/stop" in out


def test_train_export_info_and_plot(logs, tmp_path, capsys):
    policy, report = tmp_path / "p.npz", tmp_path / "r.json"
    code = main(["learn", "train", *logs, *TINY, "--steps", "40", "--val-every", "10", "-o", str(policy), "--report", str(report)])
    assert code == 0
    out = capsys.readouterr().out
    assert "train accuracy" in out and "val   accuracy" in out and "per-class recall" in out and "exported" in out
    pf = load_policy_file(policy)
    assert pf.window == 4 and pf.meta["provenance"]["steps"] == 40 and len(pf.meta["provenance"]["val_runs"]) == 1
    assert main(["learn", "info", str(policy)]) == 0
    assert json.loads(capsys.readouterr().out)["spec"]["hidden"] == 12
    assert main(["learn", "plot", str(report), "-o", str(tmp_path / "curves.png")]) == 0
    assert (tmp_path / "curves.png").stat().st_size > 1000
    # The majority-class floor is drawn beside the curve, at the report's own figure.
    import matplotlib.pyplot as plt

    import trackd.learn.report as report_module

    drawn = []
    real_draw = report_module.draw_curves
    report_module.draw_curves = lambda h, baselines=None: drawn.append(baselines) or real_draw(h, baselines=baselines)
    try:
        assert main(["learn", "plot", str(report), "-o", str(tmp_path / "curves2.png")]) == 0
    finally:
        report_module.draw_curves = real_draw
        plt.close("all")
    majority = json.loads(report.read_text())["report"]["val"]["majority"]["accuracy"]
    assert drawn == [{"r": majority}]
    assert main(["learn", "plot", "--run", logs[0], "-o", str(tmp_path / "run.png")]) == 0
    assert (tmp_path / "run.png").stat().st_size > 1000


def test_gradient_clipping_flag(logs, tmp_path, capsys):
    def settings(*flags):
        report = tmp_path / "r.json"
        assert main(["learn", "train", *logs, *TINY, "--steps", "5", "--report", str(report), *flags]) == 0
        return json.loads(report.read_text())["report"]["settings"]

    assert settings()["clip_grad_norm"] == 5.0
    assert settings("--clip-grad-norm", "2.5")["clip_grad_norm"] == 2.5
    assert settings("--clip-grad-norm", "0")["clip_grad_norm"] is None
    capsys.readouterr()
    assert main(["learn", "train", *logs, *TINY, "--steps", "5", "--clip-grad-norm", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["trackd: error: gradient clipping norm must be > 0, got -1 (0 on the command line: no clipping)"]


def test_checkpoint_resume_and_export(logs, tmp_path, capsys):
    ckpt = tmp_path / "c.pt"
    assert main(["learn", "train", *logs, *TINY, "--steps", "10", "--checkpoint", str(ckpt)]) == 0
    assert main(["learn", "train", *logs, *TINY, "--steps", "20", "--checkpoint", str(ckpt), "--resume"]) == 0
    assert "20 steps" in capsys.readouterr().out
    assert main(["learn", "export", str(ckpt), "--mode", "mobility", "-o", str(tmp_path / "e.npz")]) == 0
    assert load_policy_file(tmp_path / "e.npz").window == 4


def test_transfer_compare(logs, tmp_path, capsys):
    src = tmp_path / "src.npz"
    assert main(["learn", "train", *logs, *TINY, "--steps", "60", "-o", str(src)]) == 0
    capsys.readouterr()
    code = main(["learn", "train", *logs, *TINY, "--steps", "200", "--val-every", "5", "--init-from", str(src),
                 "--target-accuracy", "0.5", "--compare-scratch", "--report", str(tmp_path / "t.json")])
    assert code == 0
    assert "steps to 50.0%: transfer" in capsys.readouterr().out
    assert main(["learn", "plot", str(tmp_path / "t.json"), "-o", str(tmp_path / "t.png")]) == 0


def test_transfer_compare_over_seeds_reports_the_mean_and_each_seed(logs, tmp_path, capsys):
    src = tmp_path / "src.npz"
    assert main(["learn", "train", *logs, *TINY, "--steps", "60", "-o", str(src)]) == 0
    capsys.readouterr()
    report = tmp_path / "t.json"
    code = main(["learn", "train", *logs, *TINY, "--steps", "40", "--val-every", "5", "--init-from", str(src),
                 "--target-accuracy", "0.5", "--compare-scratch", "--compare-seeds", "2", "--report", str(report),
                 "-o", str(tmp_path / "out.npz")])
    assert code == 0
    out = capsys.readouterr().out
    assert "steps to 50.0% (mean of 2 seeds): transfer" in out
    each = next(line for line in out.splitlines() if line.startswith("each seed alone: "))
    assert each.count("transfer") == 2
    saved = json.loads(report.read_text())["report"]
    assert len(saved["comparison"]["per_seed"]) == 2
    assert [h["step"] for h in saved["histories"]["scratch"]] == list(range(5, 45, 5))  # every step of the budget
    kept = load_policy_file(tmp_path / "out.npz")
    assert kept.window == 4 and kept.meta["provenance"]["steps"] == 40  # the first seed's transfer run, whole budget
    assert main(["learn", "plot", str(report), "-o", str(tmp_path / "t.png")]) == 0


def test_compare_seeds_without_a_comparison_is_refused(logs, capsys):
    assert main(["learn", "train", *logs, *TINY, "--compare-seeds", "3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--compare-seeds" in err[0] and "--compare-scratch" in err[0]


def test_edit_cut_merge_and_refusal(logs, tmp_path, capsys):
    out = tmp_path / "e.tlog"
    assert main(["learn", "edit", logs[0], "--cut", "0:0.2", "-o", str(out)]) == 0
    assert read_run(out).header["edit"]["operations"] == ["cut 0:0.2"]
    assert main(["learn", "edit", logs[0], logs[1], "-o", str(tmp_path / "m.tlog")]) == 0
    assert len(read_run(tmp_path / "m.tlog").ticks) == 120
    capsys.readouterr()
    assert main(["learn", "edit", logs[0], "--cut", "1:2", "-o", str(tmp_path / "x.tlog")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not idle" in err[0] and "applied action" in err[0]
    assert not (tmp_path / "x.tlog").exists()


def test_bad_inputs_are_one_line_errors(tmp_path, capsys):
    assert main(["learn", "train", str(tmp_path / "absent.tlog"), *TINY]) == 2
    assert main(["learn", "info", str(tmp_path / "absent.npz")]) == 2
    (tmp_path / "junk.npz").write_bytes(b"junk")
    assert main(["learn", "info", str(tmp_path / "junk.npz")]) == 2
    assert main(["learn", "train", str(tmp_path / "a.tlog"), "--resume"]) == 2
    errors = capsys.readouterr().err.strip().splitlines()
    assert len(errors) == 4 and all(line.startswith("trackd: error: ") for line in errors)


@pytest.mark.timeout(120)
def test_distributed_training_with_two_cpu_processes(logs, tmp_path):
    policy = tmp_path / "ddp.npz"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
           "-m", "trackd.learn.distributed", *logs, *TINY, "--steps", "12", "--val-every", "4", "-o", str(policy)]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=110)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.count("exported") == 1  # rank 0 alone reports and exports
    assert load_policy_file(policy).meta["provenance"]["steps"] == 12
