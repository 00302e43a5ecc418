from trackd.runtime.summary import RunResult, Stage, summary_lines


def test_summary_of_a_delivered_run():
    result = RunResult(
        reason="course ended: delivered",
        outcome="delivered",
        ready_after_s=0.4,
        duration_s=66.0,
        ticks=660,
        tasks={"imu": {"rate_hz": 30.0, "target_hz": 30.0, "period_error_ms": {"p50": 0.7, "p99": 3.8, "max": 9.0},
                       "skipped": 1, "overruns": 0}},
        faults={"imu-stale": 2},
        faults_after_ready={"imu-stale": 1},
        stages=[Stage("safe stop", True, 0.01), Stage("close link", False, 2.0, "timed out after 2 s")],
        log_paths=["runs/logs/run-1.tdlog"],
        safe_stop_acked=True,
        sources={"teleop": 650, "safe-stop": 10},
    )
    text = "\n".join(summary_lines(result))
    assert text.startswith("trackd run: DELIVERED")
    assert "66.0 s, 660 policy ticks" in text and "READY after 0.40 s" in text
    assert "30.00" in text and "0.70/3.80/9.00" in text
    assert "imu-stale ×1 after READY" in text
    assert "close link: timed out after 2 s" in text
    assert "runs/logs/run-1.tdlog" in text and "acknowledged" in text


def test_summary_of_an_unfinished_run_without_a_log():
    text = "\n".join(summary_lines(RunResult(reason="SIGINT received")))
    assert "NOT DELIVERED (unfinished)" in text and "none (no frame sink configured)" in text
    assert "not sent" in text
