"""The mrta-opt command line."""

from __future__ import annotations

import subprocess
import sys

import mrta_opt
from mrta_opt.cli import main
from mrta_opt.compare import default_worlds


def test_main_job_command_prints_its_table():
    out = subprocess.run(
        [sys.executable, "-m", "mrta_opt.cli", "compare", "-q"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    assert "worlds (default-worlds)" in out.stdout
    assert "greedy" in out.stdout and "median % of" in out.stdout


def test_default_worlds_are_embedded():
    ds = default_worlds()
    assert len(ds) >= 8 and {p.n_agents for p in ds} >= {3, 5, 10}


def test_generate_solve_compare_round_trip(tmp_path, capsys):
    world = tmp_path / "w.json"
    assert main(["generate", "--agents", "3", "--tasks", "6", "--seed", "1", "-o", str(world)]) == 0
    assert isinstance(mrta_opt.load(world), mrta_opt.Problem)
    sol = tmp_path / "s.json"
    assert main(["solve", str(world), "--method", "bruteforce", "-o", str(sol)]) == 0
    assert "optimal" in capsys.readouterr().out
    assert mrta_opt.load(sol).status == "optimal"

    val = tmp_path / "v.json"
    assert (
        main(
            ["generate", "--paper", "validation", "--agents", "5", "--worlds", "3", "-o", str(val)]
        )
        == 0
    )
    res = tmp_path / "r.json"
    assert main(["compare", str(val), "--methods", "greedy", "-q", "-o", str(res)]) == 0
    out = capsys.readouterr().out
    assert "3 worlds" in out and "greedy" in out
    assert len(mrta_opt.load(res).solutions["greedy"]) == 3


def test_errors_are_clear(tmp_path, capsys):
    world = tmp_path / "w.json"
    main(["generate", "--agents", "2", "--tasks", "3", "-o", str(world)])
    assert main(["solve", str(world), "--method", "nope"]) == 2
    assert "unknown method 'nope'" in capsys.readouterr().err
    assert main(["compare", str(world), "--methods", "greedy,nope"]) == 2
    assert "available methods" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    assert main(["solve", str(bad), "--method", "greedy"]) == 2
    assert "corrupt JSON" in capsys.readouterr().err
    assert main(["solve", str(world), "--method", "greedy", "-O", "colour=1"]) == 2
    assert "colour" in capsys.readouterr().err


def test_methods_lists_options(capsys):
    assert main(["methods"]) == 0
    out = capsys.readouterr().out
    assert "greedy" in out and "bruteforce" in out


def test_an_os_error_is_one_line_and_exit_2(monkeypatch, capsys):
    import mrta_opt.cli as cli

    def denied(args):
        raise PermissionError(13, "Permission denied", "/srv/out.json")

    parser = cli.build_parser()
    real = parser.parse_args
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    monkeypatch.setattr(parser, "parse_args", lambda argv: real(argv).__class__(func=denied))
    assert cli.main(["methods"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == "mrta-opt: error: /srv/out.json: Permission denied"
