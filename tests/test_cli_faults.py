"""Faults a user meets, through the real CLI in a subprocess (issue 13).

Interruption (signals sent by the test), two runs on one ``--out``, an earlier
run or foreign files in ``--out``, unwritable outputs and caches, corrupt cache
entries (truncated by the test), parameter values outside the FMU's range,
runs too long to record, huge sweeps, an unreachable scheduler. Every case
ends with one line (no traceback) and leaves ``--out`` holding either nothing
new or one complete, self-consistent run, and no temporary files.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Long enough to be interrupted in each phase, short enough for the suite (about 0.5 s per simulation).
MEDIUM = ["--set", "simulation.stop=10"]
SHORT = ["--set", "simulation.stop=0.2", "--set", "controller.compare_conventional=false"]


def _env(cache: Path | None = None) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    if cache is not None:
        env["TENTACLE_COSIM_CACHE"] = str(cache)
    return env


def cli(*args: str, cache: Path | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=_env(cache))


class Running:
    """A CLI process whose stderr is a terminal (a pseudo-terminal) read line by line, as a user sees it.

    Off a terminal the CLI prints no progress; on one it draws the bars (ended by a
    carriage return) and the status lines, so that a test can act on a given line.
    """

    def __init__(self, *args: str, cache: Path | None = None, group: bool = False) -> None:
        import pty

        self._fd, tty = pty.openpty()
        self.proc = subprocess.Popen([sys.executable, "-m", "cosim.cli", *args], stdout=subprocess.PIPE,
                                     stderr=tty, stdin=subprocess.DEVNULL, text=True, cwd=ROOT, env=_env(cache),
                                     start_new_session=group)
        os.close(tty)
        self.lines: list[str] = []
        self._seen = threading.Condition()
        self.stdout = ""
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        pending = ""
        while True:
            try:
                chunk = os.read(self._fd, 4096)
            except OSError:  # EIO: the process closed its end
                chunk = b""
            if not chunk:
                break
            pending += chunk.decode(errors="replace")
            *complete, pending = re.split(r"\r\n|\r|\n", pending)
            with self._seen:
                self.lines += [line + "\n" for line in complete]
                self._seen.notify_all()
        os.close(self._fd)
        with self._seen:
            if pending:
                self.lines.append(pending)
            self.lines.append("")  # end of stream
            self._seen.notify_all()

    def wait_for(self, text: str, timeout: float = 120) -> None:
        end = time.monotonic() + timeout
        with self._seen:
            while not any(text in line for line in self.lines):
                if self.lines and self.lines[-1] == "" or time.monotonic() > end:
                    raise AssertionError(f"expected {text!r} on stderr, got:\n{''.join(self.lines)}")
                self._seen.wait(0.5)

    def finish(self, timeout: float = 300) -> tuple[int, str]:
        try:
            self.stdout, _ = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.communicate()
            raise AssertionError(f"the CLI did not exit within {timeout:g} s; stderr:\n{''.join(self.lines)}") from None
        self._reader.join(timeout)
        return self.proc.returncode, "".join(self.lines)


#: The progress bars and status lines a terminal gets (cosim.progress); what is left are results and errors.
PROGRESS = re.compile(r"(dsmc|conventional) run[ :]|sweep[ :\d]|building FMI|plant FMU: |compil(ing|ed) |"
                      r"\S+: generated C|writing |wrote |rendering ")


def messages(stderr: str) -> list[str]:
    """The lines of stderr that are not progress reports or status lines."""
    return [line for line in stderr.splitlines() if line.strip() and not PROGRESS.match(line.strip())]


def assert_nothing_or_one_run(out: Path) -> dict | None:
    """``out`` is absent, or one complete, self-consistent run; no temporary files beside it."""
    from cosim.outdir import check_run

    leftovers = sorted(p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}."))
    assert leftovers == [], f"temporary files left beside {out}: {leftovers}"
    if not out.exists():
        return None
    check_run(out)  # every file listed in the manifest, with its size and hash, and nothing else
    hidden = [p for p in out.rglob(".*")]
    assert hidden == [], f"temporary files in the run: {hidden}"
    summary = json.loads((out / "summary.json").read_text())
    rows = sum(1 for _ in open(out / "results.csv")) - 1
    assert rows == summary["results_rows"] and summary["results_rows"] <= summary["steps"] + 1
    assert (out / "scenario.toml").is_file() and isinstance(summary["interrupted"], bool)
    if (out / "conventional").exists():
        base = json.loads((out / "conventional" / "summary.json").read_text())
        assert sum(1 for _ in open(out / "conventional" / "results.csv")) - 1 == base["results_rows"]
    return summary


# -- SIGINT / SIGTERM during a run ----------------------------------------------------------------


def test_interrupted_while_building_leaves_nothing(tmp_path):
    """A fresh cache: the signal lands while the FMU is generated and compiled."""
    out = tmp_path / "results"
    run = Running("run", "--out", str(out), *MEDIUM, cache=tmp_path / "cache")
    time.sleep(2.5)
    assert run.proc.poll() is None
    run.proc.send_signal(signal.SIGINT)
    rc, err = run.finish()
    assert rc == 130, err
    assert "Traceback" not in err and len(messages(err)) == 1, err
    assert "nothing was written" in err
    assert assert_nothing_or_one_run(out) is None
    cache_files = [p.name for p in (tmp_path / "cache").rglob("*") if p.is_file()]
    assert not [n for n in cache_files if n.startswith(("tmp", "."))], cache_files


@pytest.mark.parametrize(("moment", "sig"), [("dsmc run [", signal.SIGINT), ("conventional run [", signal.SIGTERM),
                                             ("conventional run:", signal.SIGINT)])
def test_interrupted_run_keeps_what_was_recorded(tmp_path, moment, sig):
    out = tmp_path / "results"
    run = Running("run", "--out", str(out), *MEDIUM)
    run.wait_for(moment)
    run.proc.send_signal(sig)
    rc, err = run.finish()
    assert rc == 130, err
    assert "Traceback" not in err and len(messages(err)) == 1, err
    assert f"interrupted by {sig.name}" in err
    summary = assert_nothing_or_one_run(out)
    assert summary is not None and summary["interrupted"] is True and summary["interrupted_by"] == sig.name
    if moment == "dsmc run [":
        assert not summary["completed"] and not (out / "conventional").exists()
    else:  # the finished DSMC run is never lost because the baseline (or the figures) was interrupted
        assert summary["completed"] and summary["simulated_time_s"] == pytest.approx(10.0)
        # what the figure workers drew of the DSMC run while the baseline ran is gone with the figures
        assert summary["figures"] is False and not (out / "figures").exists()
    if moment == "conventional run [":
        base = json.loads((out / "conventional" / "summary.json").read_text())
        assert base["interrupted"] is True and not base["completed"]
    if moment == "conventional run:":
        assert summary["figures"] is False and not (out / "animation.gif").exists()


def test_interrupt_replaces_an_earlier_run_as_a_whole(tmp_path):
    out = tmp_path / "results"
    first = cli("run", "--out", str(out), *SHORT, "--no-figures")
    assert first.returncode == 0, first.stderr
    run = Running("run", "--out", str(out), *MEDIUM, "--set", "plant.parameters.object.m=1.4")
    run.wait_for("dsmc run [")
    run.proc.send_signal(signal.SIGINT)
    rc, err = run.finish()
    assert rc == 130, err
    summary = assert_nothing_or_one_run(out)
    assert summary["interrupted"] and summary["meta"]["true_mass_kg"] == 1.4


# -- the output directory ------------------------------------------------------------------------


def test_two_runs_on_one_out_at_once(tmp_path):
    out = tmp_path / "results"
    a = Running("run", "--out", str(out), *MEDIUM, "--no-figures")
    b = Running("run", "--out", str(out), *MEDIUM, "--no-figures", "--set", "plant.parameters.object.m=1.4")
    (rc_a, err_a), (rc_b, err_b) = a.finish(), b.finish()
    assert sorted([rc_a, rc_b]) == [0, 2], err_a + err_b
    refused = err_a if rc_a == 2 else err_b
    assert "another run (pid" in refused and "Traceback" not in refused and len(messages(refused)) == 1
    summary = assert_nothing_or_one_run(out)
    assert summary["completed"] and summary["meta"]["true_mass_kg"] == (1.0 if rc_a == 0 else 1.4)


@pytest.mark.slow
def test_second_run_refused_while_the_first_is_writing(tmp_path):
    out = tmp_path / "results"
    a = Running("run", "--out", str(out), *MEDIUM, "--no-figures")
    a.wait_for("dsmc run [")
    # Held there (stopped, its lock held) while the second run starts: the first one's 0.3 s of simulating and
    # writing left is shorter than the second's start-up, which then found the directory free now and then.
    os.kill(a.proc.pid, signal.SIGSTOP)
    try:
        b = cli("run", "--out", str(out), *SHORT)
    finally:
        os.kill(a.proc.pid, signal.SIGCONT)
    assert b.returncode == 2 and f"pid {a.proc.pid}" in b.stderr and "Traceback" not in b.stderr, b.stderr
    rc, err = a.finish()
    assert rc == 0, err
    assert assert_nothing_or_one_run(out)["completed"]


def test_stale_lock_and_temporary_directory_of_a_killed_run_are_taken_over(tmp_path):
    out = tmp_path / "results"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    lock = tmp_path / ".results.lock"
    lock.write_text(json.dumps({"pid": dead.pid, "host": os.uname().nodename, "started": None}))
    (tmp_path / f".results.tmp-{dead.pid}-abc123").mkdir()
    (tmp_path / f".results.tmp-{dead.pid}-abc123" / "results.csv").write_text("half")
    proc = cli("run", "--out", str(out), *SHORT, "--no-figures")
    assert proc.returncode == 0, proc.stderr
    assert not lock.exists()
    assert assert_nothing_or_one_run(out)["completed"]


@pytest.mark.slow
def test_an_earlier_run_is_replaced_as_a_whole_and_plot_refuses_mixed_runs(tmp_path):
    out = tmp_path / "results"
    first = cli("run", "--out", str(out), "--set", "simulation.stop=0.3", "--set", "plant.parameters.object.m=1.4",
                "--set", "output.animation=false")
    assert first.returncode == 0, first.stderr
    assert (out / "conventional").is_dir() and (out / "figures").is_dir()
    keep = tmp_path / "baseline-of-1.4kg"
    shutil.copytree(out / "conventional", keep)
    second = cli("run", "--out", str(out), *SHORT, "--no-figures")
    assert second.returncode == 0, second.stderr
    summary = assert_nothing_or_one_run(out)
    assert summary["meta"]["true_mass_kg"] == 1.0
    assert not (out / "conventional").exists() and not (out / "figures").exists()  # nothing of the 1.4 kg run
    # A leftover baseline copied in by hand: plot refuses to pair it with this run.
    shutil.copytree(keep, out / "conventional")
    plot = cli("plot", str(out), "--no-animation")
    assert plot.returncode == 2 and "files from different runs" in plot.stderr and "conventional/" in plot.stderr
    assert "Traceback" not in plot.stderr
    shutil.rmtree(out / "conventional")
    plot = cli("plot", str(out), "--no-animation")
    assert plot.returncode == 0, plot.stderr
    from cosim.outdir import check_run

    check_run(out)  # the manifest lists the figures plot wrote


def test_files_no_run_wrote_are_never_touched(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("my notes")
    proc = cli("run", "--out", str(out), *SHORT)
    assert proc.returncode == 2 and "notes.txt" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"] and (out / "notes.txt").read_text() == "my notes"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]


def _read_only_dir(tmp_path: Path) -> Path:
    """A directory this process cannot write: by its mode, or (root ignores modes) below a file."""
    d = tmp_path / "read-only"
    d.mkdir()
    d.chmod(0o555)
    try:
        (d / "probe").write_text("")
    except OSError:
        return d
    (d / "probe").unlink()
    d.chmod(0o755)
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    return blocker / "dir"


@pytest.mark.parametrize("kind", ["file", "read-only"])
def test_unusable_out_is_refused_before_simulating(tmp_path, kind):
    if kind == "file":
        out = tmp_path / "results"
        out.write_text("not a directory")
    else:
        out = _read_only_dir(tmp_path) / "results"
    started = time.perf_counter()
    proc = cli("run", "--out", str(out), "--set", "simulation.stop=5")
    elapsed = time.perf_counter() - started
    assert proc.returncode == 2 and "--out" in proc.stderr and "Errno" not in proc.stderr, proc.stderr
    assert "dsmc run" not in proc.stderr and len(messages(proc.stderr)) == 1
    assert elapsed < 30, elapsed  # refused before the simulation, not after it


# -- up-front checks -----------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "value"), [("object.m", "-1"), ("arm1.m[3]", "0"), ("arm1.c[3]", "-0.5")])
def test_fmu_parameters_checked_against_the_model_description_before_running(tmp_path, name, value):
    out = tmp_path / "results"
    proc = cli("run", "--out", str(out), *SHORT, "--set", f"plant.parameters.{name}={value}")
    assert proc.returncode == 2, proc.stderr
    assert f"plant.parameters.{name}" in proc.stderr and "the FMU's range" in proc.stderr
    assert "dsmc run" not in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_a_run_too_long_to_record_is_refused_with_the_limit(tmp_path):
    out = tmp_path / "results"
    proc = cli("run", "--out", str(out), "--set", "simulation.stop=1e5")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert "simulation.stop" in proc.stderr and "at most 1 GiB" in proc.stderr and "simulation.stop <=" in proc.stderr
    assert not out.exists()


def test_build_fmu_into_a_directory_is_refused_without_a_stray_file(tmp_path):
    target = tmp_path / "dir"
    target.mkdir()
    proc = cli("build-fmu", "-o", str(target), "-q")
    assert proc.returncode == 2 and "expected a file path" in proc.stderr and "Errno" not in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir"] and list(target.iterdir()) == []


def test_every_subcommand_documents_itself_and_its_exit_codes():
    for command in ("build-fmu", "run", "plot", "analyze", "sweep"):
        proc = cli(command, "--help")
        assert proc.returncode == 0, proc.stderr
        text = " ".join(proc.stdout.split()).lower()
        assert "exit status" in text and " 2 " in text, (command, proc.stdout)
        assert len(proc.stdout.split("\n\n")[1]) > 40, (command, proc.stdout)  # a description paragraph


def test_the_suite_uses_its_own_build_cache():
    from fmu_plant.cache import cache_root

    assert ".pytest_cache" in str(cache_root()) or "tentacle-test-cache" in str(cache_root())
    assert cache_root() != Path.home() / ".cache" / "tentacle-cosim"


# -- the build cache -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def warm_cache(tmp_path_factory):
    """The suite's cache with the paper plant and the controllers' libraries built."""
    proc = cli("run", "--out", str(tmp_path_factory.mktemp("warm") / "r"), "--set", "simulation.stop=0.2",
               "--no-figures")
    assert proc.returncode == 0, proc.stderr
    from fmu_plant.cache import cache_root

    return cache_root()


@pytest.fixture
def cache(tmp_path, warm_cache):
    """A copy of the warm cache that a test may damage."""
    copy = tmp_path / "cache"
    shutil.copytree(warm_cache, copy)
    return copy


@pytest.mark.slow
@pytest.mark.parametrize("records", [True, False], ids=["recorded", "legacy-unrecorded"])
def test_truncated_library_in_the_cache_is_reported_and_rebuilt(tmp_path, cache, records):
    libraries = sorted((cache / "functions").glob("*.so"))
    assert libraries
    sizes = {p.name: p.stat().st_size for p in libraries}
    for p in libraries:
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
        if not records:
            Path(f"{p}.sha256").unlink(missing_ok=True)
    proc = cli("run", "--out", str(tmp_path / "r"), "--set", "simulation.stop=0.2", "--no-figures", cache=cache)
    assert proc.returncode == 0, proc.stderr
    reports = [line for line in proc.stderr.splitlines() if "is corrupt" in line]
    assert len(reports) == len(libraries) and all("rebuilding" in line for line in reports), proc.stderr
    # Every damaged entry was removed; those this run uses (trajectory, force distribution, both laws) were
    # rebuilt whole. Entries of other tests' configurations stay removed until they are needed.
    rebuilt = {p.name: p.stat().st_size for p in libraries if p.exists()}
    assert {n.split("-")[0] for n in rebuilt} >= {"ik_step", "dsmc_law_2x7", "conventional_law_2x7"}, rebuilt
    assert all(rebuilt[n] == sizes[n] for n in rebuilt)


@pytest.mark.parametrize("damage", ["truncated", "empty"])
def test_corrupt_fmu_in_the_cache_is_reported_and_rebuilt(tmp_path, cache, damage):
    fmus = sorted((cache / "fmu").glob("*.fmu"))
    assert fmus
    for p in fmus:
        p.write_bytes(b"" if damage == "empty" else p.read_bytes()[: p.stat().st_size // 3])
    proc = cli("build-fmu", cache=cache)
    assert proc.returncode == 0 and "from cache" not in proc.stdout and "is corrupt" in proc.stderr, proc.stderr
    run = cli("run", "--out", str(tmp_path / "r"), *SHORT, "--no-figures", cache=cache)
    assert run.returncode == 0 and "Traceback" not in run.stderr, run.stderr


def test_plant_fmu_that_is_not_an_fmu_gets_one_line_naming_it(tmp_path):
    bogus = tmp_path / "plant.fmu"
    bogus.write_text("this is not a zip archive")
    out = tmp_path / "results"
    proc = cli("run", "--out", str(out), *SHORT, "--set", f"plant.fmu={bogus}")
    assert proc.returncode == 2 and str(bogus) in proc.stderr and "not a valid FMU" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and len(messages(proc.stderr)) == 1
    assert not out.exists()


@pytest.mark.parametrize("command", [["build-fmu"], ["run", *SHORT]])
def test_unwritable_cache_gets_one_line_naming_it(tmp_path, command):
    cache = _read_only_dir(tmp_path) / "cache"
    out = ["--out", str(tmp_path / "results")] if command[0] == "run" else []
    started = time.perf_counter()
    proc = cli(*command, *out, cache=cache)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert str(cache) in proc.stderr and "TENTACLE_COSIM_CACHE" in proc.stderr and len(messages(proc.stderr)) == 1
    assert time.perf_counter() - started < 30
    assert not (tmp_path / "results").exists()


# -- sweeps ----------------------------------------------------------------------------------------


def test_huge_sweep_is_refused_with_its_count(tmp_path):
    started = time.perf_counter()
    proc = cli("sweep", "--grid", "object.m=0:1:100000", "--grid", "object.length=0.1:0.3:100",
               "--out", str(tmp_path / "s"), timeout=20)
    assert proc.returncode == 2 and "10000000 points" in proc.stderr and "--max-points" in proc.stderr, proc.stderr
    assert time.perf_counter() - started < 30 and not (tmp_path / "s").exists()
    proc = cli("sweep", "--grid", "object.m=0.8:1.4:30", "--max-points", "20", "--out", str(tmp_path / "s"))
    assert proc.returncode == 2 and "30 points" in proc.stderr


def test_unreachable_scheduler_says_connecting_and_fails_within_the_timeout(tmp_path):
    run = Running("sweep", "--grid", "object.m=0.8,1.4", "--scheduler", "tcp://127.0.0.1:1", "--connect-timeout",
                  "2", "--out", str(tmp_path / "s"))
    run.wait_for("connecting to tcp://127.0.0.1:1", timeout=60)
    connected_at = time.perf_counter()
    rc, err = run.finish(timeout=60)
    assert rc == 2 and "cannot connect within 2 s" in err and "Traceback" not in err, err
    assert time.perf_counter() - connected_at < 10
    assert not (tmp_path / "s").exists()
    assert "default 10" in " ".join(cli("sweep", "--help").stdout.split())


@pytest.mark.slow
@pytest.mark.parametrize("local_workers", ["threads", "processes"])
def test_interrupted_sweep_prints_one_line_and_resumes(tmp_path, local_workers):
    out = tmp_path / "s"
    # 8 points: after the first, the other 7 take longer than the signal takes to land, also on a loaded host
    # (with 4, the sweep once ended before the interrupt)
    args = ["sweep", "--grid", "object.m=0.8:1.4:8", "--set", "simulation.stop=6", "--set",
            "controller.compare_conventional=false", "--workers", "2", "--local-workers", local_workers,
            "--out", str(out), "--no-figure"]
    run = Running(*args, group=True)
    run.wait_for("sweep 1/8")
    os.killpg(run.proc.pid, signal.SIGINT)  # as Ctrl-C does: the whole process group, workers included
    rc, err = run.finish()
    assert rc == 130 and "Traceback" not in err, err
    assert [line for line in messages(err)] == [line for line in messages(err) if "interrupted" in line]
    assert len(messages(err)) == 1, err
    again = cli(*args)
    assert again.returncode == 0, again.stderr
    assert "finished before" in again.stdout
    finished_before = int(again.stdout.split(" run now, ")[1].split()[0])
    assert finished_before >= 1, again.stdout


def _session_processes(sid: int) -> list[int]:
    """The live (not zombie) processes of session ``sid`` (Linux: from /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # ended meanwhile
            continue
        if int(fields[3]) == sid and fields[0] != "Z":  # fields after the name: state, ppid, pgrp, session
            found.append(int(stat.parent.name))
    return found


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads the process table from /proc")
def test_a_killed_sweep_leaves_no_worker_or_fork_server_behind(tmp_path):
    """SIGKILL gives the CLI no chance to close its cluster: the workers and their fork server end on their own."""
    args = ["sweep", "--grid", "object.m=0.8:1.4:4", "--set", "simulation.stop=6", "--set",
            "controller.compare_conventional=false", "--workers", "2", "--local-workers", "processes",
            "--out", str(tmp_path / "s"), "--no-figure"]
    run = Running(*args, group=True)  # a session of its own: every process it starts is in it
    run.wait_for("sweep 1/4")
    assert len(_session_processes(run.proc.pid)) >= 4  # the CLI, the fork server, two workers (and helpers)
    run.proc.kill()
    run.finish()
    end = time.monotonic() + 30
    while _session_processes(run.proc.pid) and time.monotonic() < end:
        time.sleep(0.2)
    left = {pid: Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")[:200]
            for pid in _session_processes(run.proc.pid)}
    assert not left, f"processes outlived the killed sweep: {left}"


def test_manifest_lists_every_file_of_a_run(tmp_path):
    out = tmp_path / "results"
    proc = cli("run", "--out", str(out), *SHORT, "--no-figures")
    assert proc.returncode == 0, proc.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    listed = set(manifest["files"])
    assert listed == {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()} - {"manifest.json"}
