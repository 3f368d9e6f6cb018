"""Parameter sweeps on Dask: grids, validation, the local default, an existing cluster, resume, a lost worker.

The cluster tests start a real Dask scheduler and two workers as separate
processes, on the loopback interface only, and always tear them down.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from cosim import cli, sweep_worker
from cosim.scenario import ScenarioError
from cosim.sweep import run_sweep
from cosim.sweep_plan import SweepError, expand, parse_grid, plan_sweep, target_of
from cosim.sweep_table import DEFINITION, TABLE, columns, read_table, write_table
from cosim.sweep_worker import point_task, release_worker_loop, run_point

ROOT = Path(__file__).resolve().parents[1]
SHORT = ["simulation.stop=0.3", "controller.compare_conventional=false"]
LOOPBACK = "127.0.0.1"


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def _sweep_cli(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim.cli", "sweep", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=_env())


# -- a real cluster on loopback: one scheduler and two workers, each its own process ----------------


class DaskProcesses:
    """A scheduler and workers started with ``python -m dask``, torn down by :meth:`stop`."""

    def __init__(self, directory: Path, scheduler_env: dict[str, str] | None = None) -> None:
        self.dir = directory
        self.scheduler_env = scheduler_env or {}
        self.procs: list[subprocess.Popen] = []
        self.workers: list[subprocess.Popen] = []
        self.address = ""

    def _start(self, argv: list[str], log: str, env: dict[str, str] | None = None) -> subprocess.Popen:
        out = open(self.dir / log, "wb")  # noqa: SIM115 - closed with the process in stop()
        proc = subprocess.Popen([sys.executable, "-m", "dask", *argv], stdout=out, stderr=subprocess.STDOUT,
                                cwd=ROOT, env={**_env(), **(env or {})})
        proc.log = out  # type: ignore[attr-defined]
        self.procs.append(proc)
        return proc

    def start(self, n_workers: int = 2, timeout: float = 60) -> DaskProcesses:
        from distributed import Client

        file = self.dir / "scheduler.json"
        self._start(["scheduler", "--host", LOOPBACK, "--port", "0", "--dashboard-address", f"{LOOPBACK}:0",
                     "--scheduler-file", str(file)], "scheduler.log", self.scheduler_env)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not file.is_file():
            time.sleep(0.1)
        if not file.is_file():
            raise RuntimeError(f"no scheduler within {timeout} s: {(self.dir / 'scheduler.log').read_text()}")
        self.address = json.loads(file.read_text())["address"]
        assert self.address.startswith(f"tcp://{LOOPBACK}:")
        for i in range(n_workers):
            self.workers.append(self._start(
                ["worker", "--scheduler-file", str(file), "--nthreads", "1", "--nworkers", "1", "--no-nanny",
                 "--host", LOOPBACK, "--dashboard-address", f"{LOOPBACK}:0", "--name", f"w{i}",
                 "--local-directory", str(self.dir / f"w{i}"), "--death-timeout", "60"], f"worker{i}.log"))
        with Client(self.address, timeout=timeout) as client:
            client.wait_for_workers(n_workers, timeout=timeout)
            self.pids = client.run(os.getpid)  # worker address -> pid
        return self

    def stop(self) -> None:
        for proc in reversed(self.procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in reversed(self.procs):
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
            proc.log.close()  # type: ignore[attr-defined]


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    cluster = DaskProcesses(tmp_path_factory.mktemp("dask"))
    try:
        yield cluster.start()
    finally:
        cluster.stop()


@pytest.fixture
def own_dask_cluster(tmp_path, request):
    """A cluster of its own, for a test that kills a worker; ``request.param``: the scheduler's allowed failures."""
    allowed = getattr(request, "param", None)
    env = {} if allowed is None else {"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": str(allowed)}
    cluster = DaskProcesses(tmp_path, env)
    cluster.allowed_failures = allowed
    try:
        yield cluster.start()
    finally:
        cluster.stop()


# -- the points ------------------------------------------------------------------------------------


def test_grid_ranges_lists_and_their_product():
    mass = parse_grid("object.m=0.8:1.4:13")
    assert mass.target == ("plant", "parameters", "object.m") and mass.fmu_parameter
    assert len(mass.values) == 13 and mass.values[0] == 0.8 and mass.values[1] == 0.85 and mass.values[-1] == 1.4
    assert parse_grid("simulation.controller_every=1:4:4").values == (1, 2, 3, 4)
    assert parse_grid("controller.type=dsmc,conventional").values == ("dsmc", "conventional")
    assert parse_grid("plant.fmi=2,3").values == ("2", "3")  # a string key takes the text of a number
    assert parse_grid("controller.gains.v2=5,10.5").target == ("controller", "gains", "v2")
    assert target_of("force_distribution.mu") == (("force_distribution", "mu"), False)
    assert target_of("object.length") == (("object", "length"), False)
    assert target_of("arm1.c[3]") == (("plant", "parameters", "arm1.c[3]"), True)
    points = expand([parse_grid("object.m=0.8,1.4"), parse_grid("controller.gains.v2=5,10")])
    assert points == [{"object.m": 0.8, "controller.gains.v2": 5}, {"object.m": 0.8, "controller.gains.v2": 10},
                      {"object.m": 1.4, "controller.gains.v2": 5}, {"object.m": 1.4, "controller.gains.v2": 10}]
    for bad, message in [("object.m", "expected KEY=START:STOP:COUNT"), ("object.m=1.4:0.8:3", "START <= STOP"),
                         ("object.m=0.8:1.4:0", "COUNT of 1..100000"), ("object.m=a:1:3", "finite number"),
                         ("object.m=0.8,,1", "comma-separated")]:
        with pytest.raises(SweepError, match=message):
            parse_grid(bad)
    with pytest.raises(SweepError, match="LO:HI is for --samples"):
        expand([parse_grid("object.m=0.8:1.4")])


def test_monte_carlo_samples_are_reproducible_and_inside_their_intervals():
    axes = [parse_grid("object.m=0.8:1.4"), parse_grid("controller.type=dsmc,conventional")]
    a, b, c = expand(axes, 200, seed=3), expand(axes, 200, seed=3), expand(axes, 200, seed=4)
    assert a == b and a != c and len(a) == 200
    masses = [p["object.m"] for p in a]
    assert 0.8 <= min(masses) < 0.85 and 1.35 < max(masses) <= 1.4
    assert {p["controller.type"] for p in a} == {"dsmc", "conventional"}
    with pytest.raises(SweepError, match="with --samples a range is the interval LO:HI"):
        expand([parse_grid("object.m=0.8:1.4:13")], 10)


@pytest.mark.parametrize(
    ("grid", "message"),
    [
        ("object.mass=0.8,1.4", r"--grid object\.mass: expected a scenario key .* or an FMU parameter name.*"
                                r"nearest: object\.m"),
        ("simulation.stpo=1,2", r"--grid simulation\.stpo=1: simulation\.stpo: unknown key \(did you mean 'stop'\?\)"),
        ("object.m=-1,1", r"--grid object\.m: expected a value in \[1e-06, .*got -1"),
        ("simulation.step=0.5:2:3", r"--grid simulation\.step=1\.25: simulation\.step: expected a communication"),
        ("controller.gains.v2=-1,1", r"--grid controller\.gains\.v2=-1: .*v2"),
        ("trajectory.omeg=1,2", r"--grid trajectory\.omeg=1: \[trajectory\].*omeg"),
        ("object.m=0.8:1.4", r"LO:HI is for --samples"),
    ],
)
def test_a_bad_grid_errors_before_anything_runs_and_writes_nothing(tmp_path, capsys, grid, message):
    out = tmp_path / "never"
    rc = cli.main(["sweep", "--grid", grid, "--out", str(out), "--scheduler", "tcp://127.0.0.1:9", "-q"])
    assert rc == 2
    import re

    assert re.search(message, capsys.readouterr().err), grid
    assert not out.exists()


def test_plan_validates_every_point_and_names_repeated_points_apart():
    plan = plan_sweep(None, ["controller.type=dsmc,conventional"], SHORT, samples=6, seed=1)
    assert len(plan.points) == 6 and len({p.point for p in plan.points}) == 6
    assert plan.definition()["mode"] == "monte-carlo" and plan.definition()["seed"] == 1
    assert [p.scenario.data["controller"]["type"] for p in plan.points] == [p.values["controller.type"]
                                                                            for p in plan.points]
    grid = plan_sweep(None, ["object.m=0.8,1.4", "arm1.c[3]=0.05,0.1"], SHORT)
    assert [p.scenario.data["plant"]["parameters"] for p in grid.points][1] == {"object.m": 0.8, "arm1.c[3]": 0.1}
    assert len(grid.plants) == 1 and grid.units == {"object.m": "kg", "arm1.c[3]": "N.m.s/rad"}
    assert grid.points[0].point == plan_sweep(None, ["object.m=0.8,1.0", "arm1.c[3]=0.05"], SHORT).points[0].point


def test_an_unreachable_scheduler_writes_nothing(tmp_path):
    plan = plan_sweep(None, ["object.m=0.8,1.4"], SHORT)
    with pytest.raises(OSError):
        run_sweep(plan, tmp_path / "never", scheduler="tcp://127.0.0.1:9", show_progress=False, connect_timeout=1)
    assert not (tmp_path / "never").exists()


def test_a_run_returns_its_row_as_data_and_its_own_error_as_a_failed_row():
    """What a worker does for one point, in this process."""
    # paper-table3 plans its IK from Table 3 (no periodic start at plan time): a = 0.3 m fails in the run.
    plan = plan_sweep("paper-table3", ["trajectory.a=0.03,0.3"], ["simulation.stop=0.05"])
    plant = plan.plants[plan.points[0].plant]
    rows = []
    for p in plan.points:
        task = {"run": p.run, "point": p.point, "values": p.values, "scenario": p.scenario.data,
                "source": p.scenario.source, "fmu_sha256": p.plant, "fmu_name": plant.path.name}
        rows.append(run_point(task, plant.data))
    assert rows[0]["status"] == "ok" and rows[0]["error"] == "" and rows[0]["trajectory.a"] == 0.03
    assert rows[0]["simulated_time_s"] == pytest.approx(0.05) and rows[0]["max_abs_force_N"] > 0
    assert rows[1]["status"] == "failed" and rows[1]["error"].startswith("ScenarioError: [trajectory]")
    assert all(set(columns(plan.keys)) <= set(r) for r in rows)
    json.dumps(rows)  # plain data
    with pytest.raises(ValueError, match="expected bytes of SHA-256"):  # raised: Dask retries it
        run_point({**task, "fmu_sha256": "0" * 64}, plant.data)


def test_grid_and_set_of_the_same_key_is_an_error():
    with pytest.raises(SweepError, match="also given with --set"):
        plan_sweep(None, ["object.m=0.8,1.4"], ["plant.parameters.object.m=1.2"])
    with pytest.raises(SweepError, match="the same key"):
        plan_sweep(None, ["object.m=0.8,1.4", "plant.parameters.object.m=1,2"])
    with pytest.raises(ScenarioError, match="simulation.stop"):
        plan_sweep(None, ["object.m=0.8,1.4"], ["simulation.stop=-1"])


def test_figure_of_a_sample_over_a_categorical_first_key(tmp_path):
    """sweep.png from the saved table alone: categories on x, failed points marked, no cycle values."""
    from cosim.sweep_figure import plot_sweep

    keys = ["controller.type", "object.m"]
    (tmp_path / DEFINITION).write_text(json.dumps({"keys": keys, "mode": "monte-carlo", "units": {}}))
    rows = [{"run": i, "point": f"p{i}", "controller.type": t, "object.m": m, "status": st, "error": "",
             "worker": "", "max_abs_force_N": 10.0 + i, "rms_error_cycle2_m": 1e-4 * (i + 1) if i < 3 else None}
            for i, (t, m, st) in enumerate([("dsmc", 0.9, "ok"), ("conventional", 1.2, "ok"),
                                            ("dsmc", 1.3, "ok"), ("conventional", 1.0, "failed")])]
    write_table(tmp_path, keys, rows)
    assert plot_sweep(tmp_path).read_bytes()[:4] == b"\x89PNG"


# -- running ---------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("local_workers", ["auto", "processes"])
def test_local_default_cluster_records_failed_runs_and_keeps_going(tmp_path, local_workers):
    """The embedded local cluster (two threads by default, or processes); a point out of reach fails, the others run."""
    out = tmp_path / "sweep"
    # paper-table3 plans from Table 3, so a = 0.3 m passes the plan and fails in the run (out of reach).
    proc = _sweep_cli("paper-table3", "--grid", "object.m=0.8:1.4:2", "--grid", "trajectory.a=0.03,0.3",
                      "--workers", "2", "--local-workers", local_workers,
                      "--keep-runs", "--out", str(out), *(x for s in SHORT for x in ("--set", s)))
    assert proc.returncode == 1, proc.stderr  # some runs failed
    header, rows = read_table(out)
    assert header[:4] == ["run", "point", "object.m", "trajectory.a"] and header[-3:] == ["status", "error", "worker"]
    assert [(r["object.m"], r["trajectory.a"]) for r in rows] == [(0.8, 0.03), (0.8, 0.3), (1.4, 0.03), (1.4, 0.3)]
    assert [r["status"] for r in rows] == ["ok", "failed", "ok", "failed"]
    assert all("out of reach" in r["error"] for r in rows if r["status"] == "failed")
    for r in rows:
        if r["status"] == "ok":
            assert r["max_abs_force_N"] > 0 and r["simulated_time_s"] == pytest.approx(0.3)
            assert r["rms_error_cycle2_m"] is None  # 0.3 s covers no cycle
            assert json.loads((out / "runs" / r["point"] / "summary.json").read_text())["completed"]
    definition = json.loads((out / DEFINITION).read_text())
    if local_workers == "auto":  # the loop runs in C: two threads of the command's process ran the points
        assert definition["cluster"] == "local cluster of 2 worker threads"
        labels = {r["worker"] for r in rows}
        assert len({label.split("/")[0] for label in labels}) == 1
        assert {label.split("/")[1] for label in labels} <= {"thread 0", "thread 1"}
    else:  # run in worker processes, which the sweep shut down when it was done
        assert definition["cluster"] == "local cluster of 2 worker processes"
        for pid in {int(r["worker"].rsplit(":", 1)[1]) for r in rows if r["status"] == "ok"}:
            with pytest.raises(ProcessLookupError):
                os.kill(pid, 0)
    units = json.loads((out / "sweep.units.json").read_text())
    assert units["object.m"] == "kg" and units["trajectory.a"] == "m" and units["rms_error_cycle2_m"] == "m"
    assert definition["status"] == "complete" and definition["counts"] == {"ok": 2, "diverged": 0, "failed": 2}
    assert (out / "sweep.png").read_bytes()[:4] == b"\x89PNG"
    assert "out of reach" in proc.stderr and "4 points: 2 ok" in proc.stdout


_TIMING = ("wall_time_s", "real_time_factor", "worker")


def _sequential_rows(plan) -> list[dict]:
    """The rows of ``plan``'s points run one after another in this thread."""
    release_worker_loop()
    try:
        return [run_point(point_task(plan, p), plan.plants[p.plant].data) for p in plan.points]
    finally:
        release_worker_loop()


@pytest.mark.parametrize("method", ["compiled", "ipopt"])
def test_worker_threads_give_the_rows_of_runs_one_after_another(tmp_path, method):
    """Threads of this process run the points (compiled: the loop in C; ipopt: one at a time, in Python).

    ``auto`` takes threads for the loop in C and processes for a block without a native step.
    """
    sets = [*SHORT, f"force_distribution.method={method}"] + (["simulation.stop=0.05"] if method == "ipopt" else [])
    plan = plan_sweep(None, ["object.m=0.8:1.4:4"], sets)
    from cosim.sweep_cluster import SWITCH_INTERVAL_S

    finished: list[int] = []
    intervals: list[float] = []
    before = sys.getswitchinterval()
    report = run_sweep(plan, tmp_path / "threads", workers=2, local_workers="threads", show_progress=False,
                       figure=False, on_result=lambda row: (finished.append(row["run"]),
                                                            intervals.append(sys.getswitchinterval())))
    assert report.cluster == "local cluster of 2 worker threads" and report.counts["ok"] == 4
    assert intervals == [SWITCH_INTERVAL_S] * 4 and sys.getswitchinterval() == before  # while the points run only
    assert sorted(finished[:2]) == [0, 1]  # the points start in their order, one on each thread
    expected = _sequential_rows(plan)
    assert [{k: v for k, v in r.items() if k not in _TIMING} for r in report.rows] == \
        [{k: v for k, v in r.items() if k not in _TIMING} for r in expected]
    assert {r["worker"].split("/")[0] for r in report.rows} == {f"{os.uname().nodename}:{os.getpid()}"}
    if method == "ipopt":
        auto = run_sweep(plan, tmp_path / "auto", workers=2, show_progress=False, figure=False)
        assert auto.cluster == "local cluster of 2 worker processes" and auto.counts["ok"] == 4


def test_worker_threads_are_primed_each_and_retry_environmental_errors(tmp_path, monkeypatch):
    """Each worker thread has its loop before the runs, one of them the loop the client assembled to warm the
    build cache; an OSError of a run is retried (on a loop built anew), then recorded."""
    from cosim import assembly, sweep_cluster

    plan = plan_sweep(None, ["object.m=0.8:1.4:3"], SHORT)
    primed, calls, assembled = [], {}, []
    real_assemble = assembly.assemble
    monkeypatch.setattr(assembly, "assemble", lambda *a, **k: (assembled.append(1), real_assemble(*a, **k))[1])
    real_prime, real_run = sweep_cluster.prime_worker, sweep_cluster.run_point

    def prime(task, data):
        primed.append(threading.current_thread().name)
        real_prime(task, data)

    def flaky(task, data, keep):  # run 0 fails once, run 2 every time
        calls.setdefault("assembled before the runs", len(assembled))
        calls[task["run"]] = calls.get(task["run"], 0) + 1
        if task["run"] == 2 or (task["run"] == 0 and calls[0] == 1):
            raise OSError(f"disk full (attempt {calls[task['run']]})")
        return real_run(task, data, keep)

    monkeypatch.setattr(sweep_cluster, "prime_worker", prime)
    monkeypatch.setattr(sweep_cluster, "run_point", flaky)
    try:
        report = run_sweep(plan, tmp_path / "s", workers=2, local_workers="threads", retries=1,
                           show_progress=False, figure=False)
    finally:
        release_worker_loop()
    assert sorted(primed) == ["tentacle-sweep_0", "tentacle-sweep_1"]
    # The client's loop (taken by a thread) and the other thread's; the retries build theirs.
    assert calls == {"assembled before the runs": 2, 0: 2, 1: 1, 2: 2}
    assert [r["status"] for r in report.rows] == ["ok", "ok", "failed"]
    assert report.rows[2]["error"] == "OSError: disk full (attempt 2)"


def test_an_interrupted_sweep_on_threads_keeps_its_finished_rows(tmp_path):
    """Ctrl-C in the client (here: raised by the callback of the first row) ends the threads' runs; the rows
    finished so far are written and the sweep is marked interrupted."""
    plan = plan_sweep(None, ["object.m=0.8:1.4:6"], SHORT)
    seen: list[dict] = []

    def interrupt(row):
        seen.append(row)
        raise KeyboardInterrupt

    try:
        with pytest.raises(KeyboardInterrupt):
            run_sweep(plan, tmp_path / "s", workers=2, local_workers="threads", show_progress=False, figure=False,
                      on_result=interrupt)
    finally:
        release_worker_loop()
    assert not [t for t in threading.enumerate() if t.name.startswith(sweep_worker.THREAD_PREFIX)]
    definition = json.loads((tmp_path / "s" / DEFINITION).read_text())
    assert definition["status"] == "interrupted"
    _, rows = read_table(tmp_path / "s")
    assert [r["point"] for r in rows] == [seen[0]["point"]] and rows[0]["status"] == "ok"


def test_a_run_on_a_worker_thread_ends_when_the_sweep_is_cancelled(monkeypatch):
    """A thread cannot be killed: the client's cancel ends its run at the end of a chunk of the loop in C.

    The cancel comes once the run has asked for it once (at its first row), and long before the run could
    end (60 s simulated take 0.6 s or more): the run then ends at a later chunk, having simulated some time."""
    plan = plan_sweep(None, ["object.m=1.0"], ["controller.compare_conventional=false", "simulation.stop=60"])
    p = plan.points[0]
    rows: list[dict] = []
    started = threading.Event()
    real_check = sweep_worker._Cancel.check
    monkeypatch.setattr(sweep_worker._Cancel, "check", lambda self: (started.set(), real_check(self))[1])
    worker = threading.Thread(target=lambda: rows.append(run_point(point_task(plan, p), plan.plants[p.plant].data)))
    sweep_worker.allow_thread_runs()
    try:
        worker.start()
        assert started.wait(timeout=60)
        sweep_worker.cancel_thread_runs()
        worker.join(timeout=10)
    finally:
        sweep_worker.allow_thread_runs()
        release_worker_loop()
    assert not worker.is_alive()
    assert re.fullmatch(r"stopped at t = [0-9.]+ s: the sweep was cancelled", rows[0]["error"])
    assert 0 < rows[0]["simulated_time_s"] < 60


def test_existing_scheduler_runs_the_sweep_on_its_workers(tmp_path, dask_cluster):
    """Through --scheduler; the workers build nothing: no FMU, no controller C (all from the build cache)."""
    from fmu_plant.cache import cache_root

    out = tmp_path / "sweep"
    plan = plan_sweep(None, ["object.m=0.8:1.4:4"], SHORT)  # warms the build cache as the client does
    from cosim.assembly import assemble

    assemble(plan.points[0].scenario, fmu_path=plan.plants[plan.points[0].plant].path).master.plant.close()
    cache = {p: p.stat().st_mtime_ns for p in cache_root().rglob("*") if p.is_file()}
    proc = _sweep_cli("--grid", "object.m=0.8:1.4:4", "--scheduler", dask_cluster.address, "--workers", "2",
                      "--out", str(out), "-q", *(x for s in SHORT for x in ("--set", s)))
    assert proc.returncode == 0, proc.stderr
    _, rows = read_table(out)
    assert [r["object.m"] for r in rows] == [0.8, 1.0, 1.2, 1.4] and all(r["status"] == "ok" for r in rows)
    pids = {int(r["worker"].rsplit(":", 1)[1]) for r in rows}
    assert pids <= set(dask_cluster.pids.values())
    assert {p: p.stat().st_mtime_ns for p in cache_root().rglob("*") if p.is_file()} == cache
    definition = json.loads((out / DEFINITION).read_text())
    assert definition["cluster"].startswith(dask_cluster.address)
    assert definition["plants"] and all(p["bytes"] > 10_000 for p in definition["plants"].values())


def test_resume_skips_finished_runs_and_reruns_failed_ones(tmp_path, dask_cluster):
    out = tmp_path / "sweep"
    plan = plan_sweep(None, ["object.m=0.8,1.0,1.2"], SHORT)
    first = run_sweep(plan, out, scheduler=dask_cluster.address, show_progress=False, figure=False)
    assert first.ran == 3 and first.counts["ok"] == 3
    before = (out / TABLE).read_text()
    # Nothing left to run: no cluster is contacted at all (the address is not a scheduler).
    again = run_sweep(plan_sweep(None, ["object.m=0.8,1.0,1.2"], SHORT), out, scheduler="tcp://127.0.0.1:9",
                      show_progress=False, figure=False)
    assert again.ran == 0 and again.skipped == 3 and (out / TABLE).read_text() == before
    # A failed row is run again; the finished ones are kept as they were.
    _, rows = read_table(out)
    rows[1].update(status="failed", error="RuntimeError: lost")
    write_table(out, plan.keys, rows)
    third = run_sweep(plan, out, scheduler=dask_cluster.address, show_progress=False, figure=False)
    assert third.ran == 1 and third.counts["ok"] == 3
    _, after = read_table(out)
    assert after[0] == rows[0] and after[2] == rows[2] and after[1]["status"] == "ok"
    # A grown grid runs only the new points.
    bigger = plan_sweep(None, ["object.m=0.8,0.9,1.0,1.2"], SHORT)
    fourth = run_sweep(bigger, out, scheduler=dask_cluster.address, show_progress=False, figure=False)
    assert fourth.ran == 1 and len(fourth.rows) == 4
    # Another scenario in the same directory is refused, before anything runs.
    other = plan_sweep(None, ["object.m=0.8,1.0"], [*SHORT, "force_distribution.mu=0.9"])
    with pytest.raises(SweepError, match="holds a sweep of another scenario"):
        run_sweep(other, out, scheduler="tcp://127.0.0.1:9", show_progress=False, figure=False)


def _kill_a_busy_worker_after_the_first_result(cluster: DaskProcesses, out: Path, killed: dict):
    """An ``on_result`` callback: at the first result, snapshot sweep.csv and kill a worker that holds a run."""
    from distributed import Client

    by_pid = {proc.pid: proc for proc in cluster.workers}  # --no-nanny: the process is the worker

    def callback(row: dict) -> None:
        if killed:
            return
        killed["before"] = read_table(out)[1]
        with Client(cluster.address, timeout=30) as c:
            deadline, busy = time.monotonic() + 20, []
            while time.monotonic() < deadline and not busy:
                busy = [a for a, keys in c.processing().items() if keys]
                time.sleep(0.01)
            victim = cluster.pids[busy[0]]
            # The run indices on the victim, read just before and just after the kill: a run it took meanwhile
            # is lost with it too (runs take tens of ms; closing the client before the kill let it take more).
            killed["lost"] = {k.split("-")[2] for k in c.processing()[busy[0]]}
            by_pid[victim].kill()
            killed["lost"] |= {k.split("-")[2] for k in c.processing().get(busy[0], ())}
        by_pid[victim].wait(timeout=10)
        killed["pid"] = victim

    return callback


@pytest.mark.slow
@pytest.mark.parametrize("own_dask_cluster", [None, 0], indirect=True, ids=["rescheduled", "allowed-failures=0"])
def test_a_worker_killed_mid_sweep_loses_nothing_finished(tmp_path, own_dask_cluster):
    """Kill a worker that holds runs, right after the first result arrives.

    With the scheduler's default allowed failures its runs are rescheduled on the
    survivor and finish ok; with none allowed they are recorded as failed
    (KilledWorker). Either way the sweep completes and keeps every finished row.
    """
    cluster = own_dask_cluster
    out = tmp_path / "sweep"
    plan = plan_sweep(None, ["object.m=0.8:1.4:8"], ["simulation.stop=5", "controller.compare_conventional=false"])
    killed: dict = {}
    report = run_sweep(plan, out, scheduler=cluster.address, show_progress=False, figure=False,
                       on_result=_kill_a_busy_worker_after_the_first_result(cluster, out, killed))
    assert killed.get("pid"), "no worker was killed"
    _, rows = read_table(out)
    assert len(rows) == 8 and sum(report.counts.values()) == 8
    assert all(r["status"] == "ok" or (r["status"] == "failed" and r["error"]) for r in rows)
    finished = {r["point"]: r for r in killed["before"]}
    assert finished and all(r == finished[r["point"]] for r in rows if r["point"] in finished)
    lost = [r for r in rows if str(r["run"]) in killed["lost"]]
    assert lost
    if cluster.allowed_failures == 0:  # the lost runs are marked failed
        assert report.counts["failed"] >= 1
        assert all(r["status"] == "failed" and "KilledWorker" in r["error"] for r in rows if r["status"] != "ok")
        assert {r["run"] for r in rows if r["status"] == "failed"} <= {r["run"] for r in lost}
    else:  # rescheduled: the survivor ran them
        assert report.counts["ok"] == 8
        assert all(int(r["worker"].rsplit(":", 1)[1]) != killed["pid"] for r in lost)
