"""Your own controller in our loop: a block class named by controller.type (examples/pd_gravity.py)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.assembly import assemble
from cosim.scenario import ScenarioError, load
from cosim.user_blocks import UserBlockError

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "pd_gravity.toml"


def test_the_example_runs_through_the_cli_and_reports_its_metrics(tmp_path):
    out = tmp_path / "pd"
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(EXAMPLE), "--out", str(out), "-q",
                           "--set", "output.animation=false", "--set", "simulation.stop=0.5",
                           "--set", "controller.compare_conventional=false"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] and s["meta"]["controller"] == "pd_gravity.py:PdGravity"
    # The PD law pulls the object from its 3 cm start offset towards the path within 0.5 s.
    assert s["initial_error_m"] == pytest.approx(0.03, abs=1e-9) and s["final_error_m"] < 0.02
    assert s["max_abs_force_N"] < 50.0
    # e, de and k are the DSMC's own signals: without them the metrics reading them are None, not made up.
    assert s["reach_time_s"] is None and s["gain_switch_time_s"] is None and "reach_time_user_s" in s
    names = (out / "results.csv").open().readline()
    assert '"controller.arm1.T[1]"' in names
    # The figures that need only the plant's and the trajectory's signals are drawn; Figs. 8, 9, 11 need e, de, k.
    figures = {p.name for p in (out / "figures").iterdir()}
    assert {"fig12_object_path.png", "forces.png"} <= figures and "fig09_errors.png" not in figures


def test_the_example_law_is_the_formula_of_its_docstring():
    import numpy as np

    from controllers.trajectory import arm_jacobian

    scn = load(EXAMPLE, {"simulation": {"stop": 0.01}, "controller": {"compare_conventional": False}})
    ctrl = assemble(scn).master.blocks["controller"]
    rng = np.random.default_rng(5)
    u = rng.normal(size=len(ctrl.inputs))
    k, n = 2, 7
    q, dq, q_d, dq_d, ddq_d = u[:5 * k * n].reshape(5, k, n)
    f = u[5 * k * n:].reshape(k, 2)
    expected = [0.05 * ddq_d[j] + 0.05 * dq_d[j] - 5.0 * (q[j] - q_d[j]) - 0.5 * (dq[j] - dq_d[j])
                + arm_jacobian(q[j], 0.06).T @ f[j] for j in range(k)]
    np.testing.assert_allclose(ctrl.step(0.0, u), np.ravel(expected), rtol=1e-14, atol=1e-14)


def test_bad_user_controllers_get_one_clear_error(tmp_path):
    shutil.copy(ROOT / "examples" / "pd_gravity.py", tmp_path / "pd_gravity.py")
    cases = {
        'type = "pd_gravity.py:Missing"': "expected 'Missing' in 'pd_gravity.py' to be a subclass",
        'type = "nowhere.py:PdGravity"': "expected an existing Python file",
        'type = "no_such_module_xyz:PdGravity"': "expected an importable module",
    }
    for line, message in cases.items():
        path = tmp_path / "s.toml"
        path.write_text(f"[controller]\n{line}\n")
        with pytest.raises(UserBlockError, match=message):
            assemble(load(path))
    path = tmp_path / "s.toml"
    path.write_text('[controller]\ntype = "pd_gravity.py:PdGravity"\n[controller.options]\nkq = 1.0\n')
    with pytest.raises(UserBlockError, match=r"controller.options: PdGravity does not take these options.*kq"):
        assemble(load(path))
    with pytest.raises(ScenarioError, match="controller.options: only for a controller.type class"):
        load(overrides={"controller": {"options": {"kp": 1.0}}})
    with pytest.raises(ScenarioError, match="controller.type: expected 'dsmc', 'conventional' or a block class"):
        load(overrides={"controller": {"type": "pd"}})
