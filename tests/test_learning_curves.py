"""``python -m learning.curves``: the across-seed curves of a held-out column."""

from __future__ import annotations

from learning.curves import load_curves, main


def _runs(tmp_path):
    for seed, values in ((1, ("0.0", "0.4", "0.5")), (2, ("0.0", "0.2", ""))):
        run = tmp_path / f"lstm-s{seed}"
        run.mkdir()
        rows = ["update,mean_eta,mean_delta_trade"]
        rows += [f"{10 * k},{90 + k},{v}" for k, v in enumerate(values)]
        (run / "eval.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "notes").mkdir()  # not a run folder: skipped
    return tmp_path


def test_a_column_is_read_per_seed_and_blank_cells_are_skipped(tmp_path):
    curves = load_curves(_runs(tmp_path), "mean_delta_trade")
    assert curves == {"lstm": {1: [(0, 0.0), (10, 0.4), (20, 0.5)], 2: [(0, 0.0), (10, 0.2)]}}
    assert load_curves(tmp_path)["lstm"][1][2] == (20, 92.0)


def test_the_figure_is_written_and_an_unknown_column_is_named(tmp_path, capsys):
    runs = _runs(tmp_path / "runs") if (tmp_path / "runs").mkdir() is None else None
    out = tmp_path / "curves.png"
    assert main([str(runs), "-o", str(out), "--column", "mean_delta_trade"]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert main([str(runs), "-o", str(out), "--column", "nope"]) == 2
    assert "no column 'nope'" in capsys.readouterr().err
