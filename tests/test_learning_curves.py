"""``python -m learning.curves``: the across-seed curves of PPO and ES runs."""

from __future__ import annotations

import pytest

from learning.curves import load_curves, main, smoothed


def _runs(tmp_path):
    for seed, values in ((1, ("0.0", "0.4", "0.5")), (2, ("0.0", "0.2", ""))):
        run = tmp_path / f"lstm-s{seed}"
        run.mkdir()
        rows = ["update,mean_eta,mean_delta_trade"]
        rows += [f"{10 * k},{90 + k},{v}" for k, v in enumerate(values)]
        (run / "eval.csv").write_text("\n".join(rows) + "\n")
        # a PPO run's per-update log: never read while its held-out table is there
        (run / "log.csv").write_text("update,mean_eta\n0,1\n")
    (tmp_path / "notes").mkdir()  # not a run folder: skipped
    return tmp_path


def _es_runs(tmp_path):
    for seed in (0, 1):
        run = tmp_path / f"lstm-partner-s{seed}"
        run.mkdir()
        rows = ["iteration,fitness,median_delta,pair_median_delta"]
        rows += [f"{k},0.4,{k + seed},{2 * k}" for k in range(1, 5)]
        (run / "log.csv").write_text("\n".join(rows) + "\n")
    return tmp_path


def test_a_column_is_read_per_seed_and_blank_cells_are_skipped(tmp_path):
    curves = load_curves(_runs(tmp_path), "mean_delta_trade")
    assert curves.axis == "update"
    assert curves.runs == {"lstm": {1: [(0, 0.0), (10, 0.4), (20, 0.5)], 2: [(0, 0.0), (10, 0.2)]}}
    assert load_curves(tmp_path).runs["lstm"][1][2] == (20, 92.0)


def test_es_runs_are_read_from_their_log_against_the_iteration(tmp_path):
    curves = load_curves(_es_runs(tmp_path), "median_delta")
    assert curves.axis == "iteration"
    assert curves.runs["lstm-partner"][1] == [(1, 2.0), (2, 3.0), (3, 4.0), (4, 5.0)]


def test_a_trailing_mean_averages_the_last_points_up_to_each():
    points = [(1, 0.0), (2, 2.0), (3, 4.0), (4, 10.0)]
    assert smoothed(points, 1) == points
    assert smoothed(points, 2) == [(1, 0.0), (2, 1.0), (3, 3.0), (4, 7.0)]
    assert smoothed(points, 10) == [(1, 0.0), (2, 1.0), (3, 2.0), (4, 4.0)]


def test_the_figure_is_written_and_an_unknown_column_is_named(tmp_path, capsys):
    (tmp_path / "runs").mkdir()
    runs = _runs(tmp_path / "runs")
    out = tmp_path / "curves.png"
    assert main([str(runs), "-o", str(out), "--column", "mean_delta_trade"]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert main([str(runs), "-o", str(out), "--column", "nope"]) == 2
    assert "no column 'nope'" in capsys.readouterr().err
    es = _es_runs(tmp_path / "runs")  # now PPO and ES runs side by side
    assert main([str(es), "-o", str(out)]) == 2
    assert "mixes kinds of run" in capsys.readouterr().err


def test_an_es_figure_is_drawn_smoothed(tmp_path):
    out = tmp_path / "es.svg"
    runs = _es_runs(tmp_path)
    assert main([str(runs), "-o", str(out), "--column", "pair_median_delta", "--smooth", "3"]) == 0
    assert b"<svg" in out.read_bytes()[:400]
    assert main([str(runs), "-o", str(tmp_path / "es.eps"), "--column", "median_delta"]) == 0
    assert (tmp_path / "es.eps").read_bytes()[:4] == b"%!PS"


@pytest.mark.parametrize("case", ["not a folder", "bad cell", "bad suffix", "output is the runs",
                                  "empty"])  # fmt: skip
def test_bad_input_is_named_in_one_line(tmp_path, capsys, case):
    runs = _es_runs(tmp_path / "runs") if (tmp_path / "runs").mkdir() is None else None
    out = tmp_path / "figure.png"
    if case == "not a folder":
        runs = tmp_path / "missing"
    elif case == "bad cell":
        (runs / "lstm-partner-s0" / "log.csv").write_text("iteration,median_delta\n1,abc\n")
    elif case == "bad suffix":
        out = tmp_path / "figure.xyz"
    elif case == "output is the runs":
        out = runs
    elif case == "empty":
        runs = tmp_path / "empty"
        runs.mkdir()
    code = main([str(runs), "-o", str(out), "--column", "median_delta"])
    err = capsys.readouterr().err
    assert code == (1 if case == "empty" else 2)
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not out.is_file()


def test_a_smoothing_window_below_one_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main([str(tmp_path), "--smooth", "0"])
    assert exc.value.code == 2
    assert "at least 1" in capsys.readouterr().err
