"""``companion sim`` and ``companion analyze`` as a user runs them (in-process)."""

import json

from companion.cli import main


def test_sim_then_analyze_json(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["sim", "--agents", "3", "--duration", "20", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["analyze", str(out), "--json", "--plots"]) == 0
    summary = json.loads(capsys.readouterr().out)
    for key in ("time_to_spacing_5pct_s", "time_to_spacing_1pct_s", "decay_rate_measured_per_s",
                "decay_rate_theory_per_s", "final_spacing_error_pct", "min_separation_m",
                "rmse_m"):
        assert key in summary
    assert set(summary["rmse_m"]) == {"1", "2", "3"}
    assert set(summary["rmse_m"]["1"]) == {"x", "y", "z"}
    assert summary["final_spacing_error_pct"] < 5
    for name in ("phase_separation.png", "tracking_error.png", "trajectory.png"):
        assert (out / name).stat().st_size > 10_000


def test_analyze_one_file_prints_table(tmp_path, capsys):
    out = tmp_path / "run"
    main(["sim", "--agents", "2", "--duration", "5", "--curve", "circle", "--out", str(out)])
    capsys.readouterr()
    assert main(["analyze", str(out / "agent-001.csv")]) == 0
    text = capsys.readouterr().out
    assert "time to 5 % spacing" in text and "RMSE" in text


def test_bad_flag_value_is_one_config_line(tmp_path, capsys):
    code = main(["sim", "--feedforward", "magic", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("config error: control.feedforward:")


def test_analyze_missing_path_is_clear(tmp_path, capsys):
    assert main(["analyze", str(tmp_path / "nope")]) == 2
    assert "no flight log here" in capsys.readouterr().err
