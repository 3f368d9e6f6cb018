"""Progress and status lines: on a terminal unless --quiet, never off one (issue 14).

Off a terminal (a pipe, a log file) the CLI prints only its results (stdout) and
errors (stderr); on a terminal it draws the simulation's bar and one status
line per step that is not a loop (compiling, writing, rendering).
"""

from __future__ import annotations

import json

import pytest
from test_cli_faults import SHORT, Running, cli


def test_off_a_terminal_only_results_and_errors(tmp_path):
    proc = cli("run", "--out", str(tmp_path / "r"), *SHORT, "--no-figures")
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert json.loads(proc.stdout.split("\nresults in")[0])["max_abs_force_N"] > 0
    bad = cli("run", "--out", str(tmp_path / "bad"), "--set", "simulation.stop=-1")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "simulation.stop" in bad.stderr


def test_on_a_terminal_the_bar_and_the_status_lines(tmp_path):
    run = Running("run", "--out", str(tmp_path / "r"), *SHORT)
    rc, err = run.finish()
    assert rc == 0, err
    assert "dsmc run [" in err and " 50%" in err and "dsmc run: completed" in err
    # the paths where the user finds the files (not the run's temporary directory)
    assert f"writing {tmp_path / 'r' / 'results.csv'} (" in err
    assert "rendering 6 figures" in err and f"wrote {tmp_path / 'r' / 'figures' / 'fig08_gain_k.png'}" in err


def test_quiet_silences_a_terminal(tmp_path):
    run = Running("run", "--out", str(tmp_path / "r"), *SHORT, "--quiet")
    rc, err = run.finish()
    assert rc == 0, err
    assert err == "", err
    assert "results in" in run.stdout


@pytest.mark.slow
def test_the_build_shows_its_steps(tmp_path):
    """A fresh cache: generating the model's C, compiling and packaging each print a line."""
    run = Running("build-fmu", "-o", str(tmp_path / "plant.fmu"), cache=tmp_path / "cache")
    rc, err = run.finish()
    assert rc == 0, err
    lines = [line.strip() for line in err.splitlines() if line.strip()]
    assert lines[0].startswith("building FMI 2 plant")
    assert any(line.startswith("plant FMU: generating") for line in lines)
    assert any(line.startswith("compiling TentaclePlant") for line in lines)
    assert any(line.startswith("compiled TentaclePlant") for line in lines)
    assert lines[-1].startswith("plant FMU: packaged")
    quiet = Running("build-fmu", "-o", str(tmp_path / "again.fmu"), "--quiet", "--force", cache=tmp_path / "cache")
    rc, err = quiet.finish()
    assert rc == 0 and err == "", err
