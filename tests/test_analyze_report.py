"""``tentacle-cosim analyze``: stability.json, report.html, exit status, and the report in headless Chromium."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cosim.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _analyze(out: Path, *args: str) -> int:
    return main(["analyze", "--out", str(out), "-q", *args])


@pytest.fixture(scope="module")
def paper_report(tmp_path_factory) -> tuple[int, Path]:
    out = tmp_path_factory.mktemp("analysis_paper")
    return _analyze(out), out


@pytest.fixture(scope="module")
def failing_report(tmp_path_factory) -> tuple[int, Path]:
    """A model that violates (20): m sigma - c = 1 > k for k_conv = v1 = 0.5."""
    out = tmp_path_factory.mktemp("analysis_fail")
    rc = _analyze(out, "--set", "controller.gains.m=1.0", "--set", "controller.gains.c=0.0",
                  "--set", "analysis.points_per_cycle=6", "--set", "analysis.compare_mu=[]")
    return rc, out


def test_paper_scenario_passes_and_writes_both_files(paper_report) -> None:
    rc, out = paper_report
    assert rc == 0
    data = json.loads((out / "stability.json").read_text())
    assert data["all_conditions_hold"] is True and data["failed"] == []
    assert len(data["arms"]) == 2
    for arm in data["arms"]:
        assert arm["condition_20"]["k_conv"]["margin"] == pytest.approx(0.5)
        assert arm["condition_20"]["v2"]["margin"] == pytest.approx(10.0)
        assert len(arm["elements"]) == 7
        for el in arm["elements"]:
            assert set(el) >= {"margin_20", "margin_23", "poles", "least_k", "p"}
            assert set(el["margin_23"]) == {"k_conv", "v1", "v2", "least_k"}
            assert el["margin_20"]["v1"] == pytest.approx(0.5)
            assert el["least_k"] == pytest.approx(0.29432, rel=1e-4)
            assert el["p"]["scenario"] == pytest.approx(1.03)
            assert el["p"]["v2"] == pytest.approx(1.03, rel=1e-9)
            poles = np.array(el["poles"]["v2"]["re"]) + 1j * np.array(el["poles"]["v2"]["im"])
            assert np.allclose(np.sort(poles.real), [-199.97, -1.03], rtol=1e-9)
    cases = {(c["case"], c["mu"]): c for c in data["closed_loop"]["cases"]}
    assert set(cases) == {(k, mu) for k in ("conventional", "dsmc_lower", "dsmc_upper") for mu in (1.0, 0.5)}
    assert cases[("dsmc_lower", 1.0)]["stable"] and cases[("dsmc_upper", 0.5)]["stable"]
    assert not cases[("conventional", 0.5)]["stable"]
    assert cases[("conventional", 0.5)]["max_real_motion"] > cases[("conventional", 1.0)]["max_real_motion"]
    assert data["closed_loop"]["cases"][0]["baumgarte_residual_max"] < 1e-10
    assert data["lyapunov"] is None
    html = (out / "report.html").read_text()
    assert "CONDITION FAILS" not in html
    assert "data-all-conditions-hold='true'" in html
    # one verdict line with both findings: the paper's conditions hold, the conventional closed loop does not
    assert "data-verdict='warn'" in html
    verdict = _verdict_text(html)
    assert verdict.startswith("CONDITIONS HOLD, CLOSED LOOP UNSTABLE: the paper's conditions (20) and (23) hold "
                              "(20 counted); the closed-loop linearization finds the conventional baseline (max Re +")
    assert "1/s at mu = 1; +" in verdict and "1/s at mu = 0.5) UNSTABLE" in verdict
    assert ("Exit status 0: by default only the paper's conditions count. tentacle-cosim analyze --strict also "
            "counts the A2.2 poles and the closed-loop linearization") in verdict
    assert "with it this scenario would fail (exit status 1: closed loop conventional)" in verdict
    # the summary groups the 14 identical elements in one row, with units
    summary = html.split("id='summary'")[1].split("id='c20'")[0]
    assert summary.count("<tr>") == 2 and "all 14 (arm 1: 1-7; arm 2: 1-7)" in summary
    assert "m<br>[kg m&sup2;]" in summary and "c<br>[N m s/rad]" in summary and "h<br>[N m/rad]" in summary
    assert "src=\"http" not in html and "<link" not in html  # self-contained


def test_a_scenario_violating_condition_20_fails_with_status_1(failing_report) -> None:
    rc, out = failing_report
    assert rc == 1
    data = json.loads((out / "stability.json").read_text())
    assert data["all_conditions_hold"] is False
    failed = {(c["condition"], c["level"], c["arm"]) for c in data["failed"]}
    assert failed == {("(20)", lvl, arm) for lvl in ("k_conv", "v1") for arm in (1, 2)}
    assert all(c["margin"] == pytest.approx(-0.5) for c in data["failed"])
    el = data["arms"][0]["elements"][0]
    assert el["margin_20"]["k_conv"] == pytest.approx(-0.5) and el["holds_20"]["v2"]
    html = (out / "report.html").read_text()
    assert "CONDITION FAILS" in html and "data-all-conditions-hold='false'" in html
    assert "data-verdict='fail'" in html
    assert _verdict_text(html).startswith("CONDITION FAILS: 4 of the paper's 20 counted conditions (20), (23) FAIL")
    assert re.search(r'class="fail">-0\.5 FAIL', html)


def _verdict_text(html: str) -> str:
    """The verdict box's text without tags."""
    box = html.split("<div class='banner")[1].split("<p>Contents")[0]
    return re.sub(r"\s+", " ", re.sub(r"<[^>]+>", "", box.split(">", 1)[1])).strip()


def test_strict_counts_the_closed_loop_and_says_so(tmp_path) -> None:
    rc = _analyze(tmp_path, "--strict", "--set", "analysis.points_per_cycle=6", "--set", "analysis.compare_mu=[]")
    assert rc == 1
    html = (tmp_path / "report.html").read_text()
    assert "data-verdict='fail'" in html
    verdict = _verdict_text(html)
    assert verdict.startswith("CONDITION FAILS: the paper's conditions (20) and (23) hold (20 counted); the "
                              "closed-loop linearization finds the conventional baseline (max Re +")
    assert "--strict is on: the exit status (here 1) also counts" in verdict
    assert "closed loop conventional at conventional" in verdict


def test_bad_input_exits_with_status_2(tmp_path, capsys) -> None:
    assert _analyze(tmp_path / "a", "--set", "analysis.h=[1.0, 2.0]") == 2
    assert "analysis.h" in capsys.readouterr().err
    assert _analyze(tmp_path / "b", "--run", str(tmp_path / "missing")) == 2
    assert "--run" in capsys.readouterr().err
    assert _analyze(tmp_path / "c", "--set", "analysis.points_per_cycle=2") == 2
    assert not (tmp_path / "a" / "report.html").exists()


def test_explicit_h_is_used(tmp_path) -> None:
    # h above what v2 covers: (23) fails at v2 -> status 1
    rc = _analyze(tmp_path, "--set", "analysis.h=600.0", "--set", "analysis.points_per_cycle=4",
                  "--set", "analysis.compare_mu=[]")
    assert rc == 1
    data = json.loads((tmp_path / "stability.json").read_text())
    assert data["h_source"] == "analysis.h"
    assert {c["condition"] for c in data["failed"]} == {"(23)"}
    assert len(data["failed"]) == 14


# ----------------------------------------------------------------- Chromium ----
def _chromium() -> str | None:
    for name in ("/usr/bin/chromium", "chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _run_chromium(binary: str, profile: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [binary, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={profile}", *args]
    # Chromium writes its crash-report settings and dconf's database under HOME whatever the profile is.
    home = profile.parent / "home"
    env = {**os.environ, "HOME": str(home), "XDG_CONFIG_HOME": str(home / ".config"),
           "XDG_CACHE_HOME": str(home / ".cache")}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False, env=env)


def test_report_renders_every_figure_in_headless_chromium(paper_report, tmp_path) -> None:
    binary = _chromium()
    if binary is None:
        pytest.skip("chromium not installed (apt-get install chromium; .ci/run installs it)")
    _rc, out = paper_report
    report = out / "report.html"
    n_img = report.read_text().count("<img ")
    assert n_img >= 7
    url = report.resolve().as_uri()
    dom = _run_chromium(binary, tmp_path / "profile", "--virtual-time-budget=10000", "--dump-dom", url)
    assert dom.returncode == 0, dom.stderr[-2000:]
    # the report's inline script marks each decoded image (naturalWidth > 0) after the load event
    assert dom.stdout.count('data-rendered="yes"') == n_img
    assert 'data-rendered="no"' not in dom.stdout
    assert f'data-images-rendered="{n_img}/{n_img}"' in dom.stdout
    # the verdict as the browser renders it: both findings in one box, --strict explained beside them
    box = dom.stdout.split('class="banner warn"')[1].split("Contents:")[0]
    shown = re.sub(r"\s+", " ", re.sub(r"<[^>]+>", "", box))
    assert "CONDITIONS HOLD, CLOSED LOOP UNSTABLE: the paper's conditions (20) and (23) hold" in shown
    assert "finds the conventional baseline (max Re +" in shown and "UNSTABLE" in shown
    assert "--strict also counts" in shown and "would fail (exit status 1" in shown
    shot = tmp_path / "report.png"
    res = _run_chromium(binary, tmp_path / "profile", "--window-size=1280,4000", "--hide-scrollbars",
                        f"--screenshot={shot}", url)
    assert res.returncode == 0 and shot.is_file(), res.stderr[-2000:]
    import matplotlib.image

    pixels = matplotlib.image.imread(shot)
    assert pixels.shape[:2] == (4000, 1280)
    assert float(np.std(pixels[..., :3])) > 0.05  # not a blank page
    print(f"screenshot: {shot}")


@pytest.mark.slow
def test_lyapunov_check_along_a_recorded_run(tmp_path) -> None:
    from cosim.run import run_scenario
    from cosim.scenario import load

    run_dir = tmp_path / "run"
    scn = load(overrides={"simulation": {"stop": 0.4}, "output": {"animation": False, "interval": 0.0}})
    summary = run_scenario(scn, run_dir, show_progress=False, figures=False)
    assert summary["completed"]
    out = tmp_path / "analysis"
    # no SCENARIO: the run's own scenario.toml is analyzed
    assert _analyze(out, "--run", str(run_dir), "--set", "analysis.points_per_cycle=4",
                    "--set", "analysis.compare_mu=[]") == 0
    import matplotlib.pyplot as plt
    from figure_util import assert_no_overlapping_labels

    from cosim.analyze import analyze_scenario
    from cosim.report import figure_makers

    a = analyze_scenario(load(run_dir / "scenario.toml", {"analysis": {"points_per_cycle": 4, "compare_mu": []}}),
                         run_dir, figures=False)
    fig = figure_makers(a)["lyapunov"][1](a)
    assert_no_overlapping_labels(fig)  # the symlog dV/dt axes label at most ~5 decades per sign
    plt.close(fig)
    data = json.loads((out / "stability.json").read_text())
    runs = {r["controller"]: r for r in data["lyapunov"]}
    assert set(runs) == {"dsmc", "conventional"}
    for r in runs.values():
        assert r["identity_exact"] is True
        for arm in r["arms"]:
            assert arm["samples"] == 401
            assert arm["V_end"] < arm["V_start"]  # the start-up error (at rest vs a moving reference) decays
    conv = runs["conventional"]
    assert conv["k_F"] == 0.0 and conv["fast_step_ratio"] < 0.05
    # slow error dynamics: the recorded dV/dt is the left derivative (A1.7) + hold term
    assert all(arm["identity_rel_rms"] < 0.05 for arm in conv["arms"])
    dsmc = runs["dsmc"]
    g_c = load(run_dir / "scenario.toml").data["controller"]["gains"]["G_c"]
    assert dsmc["k_F"] == pytest.approx((5 / 6) / g_c)  # the fuzzy output peak 5/6 scaled by G_c
    assert all(arm["fraction_condition_21"] == 1.0 for arm in dsmc["arms"])  # nominal load: k_F >= |dH|
    html = (out / "report.html").read_text()
    assert "Lyapunov function along the recorded run" in html and 'data-figure="lyapunov"' in html


def test_load_estimation_linearizes_at_the_true_load(tmp_path) -> None:
    """With estimation the forces are distributed for the true mass, without it for the nominal one."""
    common = ("--set", "plant.parameters.object.m=1.4", "--set", "analysis.points_per_cycle=4",
              "--set", "analysis.compare_mu=[]")
    results = {}
    for enabled in ("true", "false"):
        _analyze(tmp_path / enabled, *common, "--set", f"load_estimation.enabled={enabled}")
        results[enabled] = json.loads((tmp_path / enabled / "stability.json").read_text())["closed_loop"]
    on, off = results["true"], results["false"]
    assert any("Load estimation is on" in n and "for 1.4 kg" in n and "-20 1/s" in n for n in on["notes"])
    assert not any("differs from the controller's nominal mass" in n for n in on["notes"])
    assert any("differs from the controller's nominal mass (1 kg)" in n for n in off["notes"])
    assert not any("Load estimation" in n for n in off["notes"])
    # the squeeze the friction cones need scales with the mass the forces are distributed for
    fx_on, fx_off = on["cases"][0]["max_abs_F_d_x_N"], off["cases"][0]["max_abs_F_d_x_N"]
    assert fx_on / fx_off == pytest.approx(1.4, rel=1e-6)
    assert all(c["on_solution"] for c in on["cases"]) and not any(c["on_solution"] for c in off["cases"])


# ----------------------------------------------------------------- figures ----
@pytest.fixture(scope="module")
def analysis():
    from cosim.analyze import analyze_scenario
    from cosim.scenario import load

    return analyze_scenario(load(overrides={"analysis": {"points_per_cycle": 6}}), figures=False)


def test_report_figures_read_at_a_glance(analysis) -> None:
    """Every report figure: no overlapping labels; k_conv visible beside v1; legends off the curves; Im from data."""
    import matplotlib.pyplot as plt
    from figure_util import assert_no_overlapping_labels

    from cosim.report import figure_makers

    makers = figure_makers(analysis)
    assert set(makers) == {"condition20", "condition23", "poles", "root_locus", "phase", "closed_loop_real",
                           "closed_loop_plane"}
    figs = {key: make(analysis) for key, (_caption, make) in makers.items()}
    for key, fig in figs.items():
        try:
            assert_no_overlapping_labels(fig)
        except AssertionError as exc:
            raise AssertionError(f"{key}: {exc}") from None
    # k_conv = v1 = 0.5 in the paper: k_conv is a ring larger than v1's square, so both show
    assert np.allclose(analysis.gains.k_conv, analysis.gains.v1)
    for key in ("condition23", "poles"):
        ax = figs[key].axes[0]
        by_label = {ln.get_label().split(" (")[0]: ln for ln in ax.get_lines()}
        ring, square = by_label["k = k_conv"], by_label["k = v1"]
        assert ring.get_markerfacecolor() == "none" and ring.get_markersize() > 1.5 * square.get_markersize()
        assert "ring around the square" in ring.get_label()
    # A2.2 poles are all real: the Im range is a narrow band and the plot says so
    poles_ax = figs["poles"].axes[0]
    assert poles_ax.get_ylim() == (-1.0, 1.0) and any("all real" in t.get_text() for t in poles_ax.texts)
    # closed loop over a cycle: the legend is beside the axes, over no curve
    fig = figs["closed_loop_real"]
    fig.canvas.draw()
    ax = fig.axes[0]
    legend_box, axes_box = ax.get_legend().get_window_extent(), ax.get_window_extent()
    assert legend_box.x0 >= axes_box.x1
    # complex plane: the Im range follows the eigenvalues (not a fixed +/-0.015), zoom rows on the least stable
    plane = figs["closed_loop_plane"]
    for col, case in enumerate(("conventional", "dsmc_lower", "dsmc_upper")):
        top, zoom = plane.axes[col], plane.axes[3 + col]
        ev = np.concatenate([np.concatenate([pt.motion_eigenvalues, pt.constraint_eigenvalues])
                             for c in analysis.cases if c.case == case for pt in c.sweep.points])
        assert top.get_ylim()[1] == pytest.approx(1.15 * np.abs(ev.imag).max())
        least = max(float(np.max(c.sweep.max_real_motion)) for c in analysis.cases if c.case == case)
        lo, hi = zoom.get_xlim()
        assert lo < least < hi and hi - lo < 0.5 * (top.get_xlim()[1] - top.get_xlim()[0])
    for fig in figs.values():
        plt.close(fig)
