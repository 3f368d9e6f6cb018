"""Sanitizer and call-sequence fuzz suite of the plant FMU (issue 12) and of the block FMUs (issue 16).

The FMU's own sources are compiled with AddressSanitizer, UndefinedBehaviorSanitizer (with
float-cast-overflow) and LeakSanitizer, ``-fno-sanitize-recover=all``, and driven by
``tests/fuzz/fmu_fuzz.c``: seeded random call sequences, a forked child per batch and per failing
sequence, a hang timeout, and a minimal reproducer printed for every failure. Both FMI versions, Co-Simulation
and Model Exchange (chosen per instance inside the sequences), both arm models.

``TENTACLE_FUZZ_SEQUENCES`` sets the number of sequences per configuration (default 5000, the CI share),
``TENTACLE_SANITIZE_ALL=1`` runs every FMI test case on the sanitizer builds (CI: a subset);
``python tests/fuzz/sanitize.py`` runs longer campaigns and measures gcov coverage.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "fuzz"))
from sanitize import build_fuzzer, run_fuzzer, sanitizers_available  # noqa: E402

CONFIGS = [("2", "lightweight", 7), ("3", "lightweight", 7), ("2", "distributed", 3), ("3", "distributed", 3)]


def _sequences() -> int:
    raw = os.environ.get("TENTACLE_FUZZ_SEQUENCES", "5000")
    if not raw.isdigit() or int(raw) < 1:
        raise ValueError(f"TENTACLE_FUZZ_SEQUENCES: expected a positive integer, got {raw!r}")
    return int(raw)


def _all_cases() -> bool:
    raw = os.environ.get("TENTACLE_SANITIZE_ALL", "0")
    if raw not in ("0", "1"):
        raise ValueError(f"TENTACLE_SANITIZE_ALL: expected 0 or 1, got {raw!r}")
    return raw == "1"


@pytest.fixture(scope="module")
def sanitizer_work(tmp_path_factory):
    work = tmp_path_factory.mktemp("fuzz")
    if not sanitizers_available(work / "probe"):
        pytest.skip("the C compiler cannot build with -fsanitize=address,undefined (libasan/libubsan missing)")
    return work


@pytest.mark.slow
@pytest.mark.parametrize(("fmi", "arm_model", "segments"), CONFIGS)
def test_fuzzed_call_sequences_find_no_crash_report_or_hang(plant_fmu, sanitizer_work, fmi, arm_model, segments):
    work = sanitizer_work / f"fmi{fmi}-{arm_model}"
    work.mkdir()
    exe = build_fuzzer(plant_fmu(arm_model, fmi, 2, segments), fmi, work)
    n = _sequences()
    status, out, summary = run_fuzzer(exe, seed=12, sequences=n)
    print(out[-2000:])
    assert summary, out[-4000:]
    assert status == 0 and summary["failures"] == 0, out[-20000:]
    assert summary["sequences"] == n and summary["calls"] > 10 * n


#: Block FMUs (issue 16): the discrete core behind the same wrappers; (kind, scenario, FMI version).
BLOCK_CONFIGS = [("controller", "paper", "2"), ("trajectory", "paper", "2"), ("force", "paper", "2"),
                 ("load", "paper-estimated", "2"), ("force", "paper-estimated", "3"), ("trajectory", "paper", "3")]


@pytest.mark.slow
@pytest.mark.parametrize(("kind", "scenario", "fmi"), BLOCK_CONFIGS)
def test_fuzzed_call_sequences_of_block_fmus_find_no_crash_report_or_hang(sanitizer_work, kind, scenario, fmi):
    from cosim.scenario import load
    from fmu_plant.block_fmu import build_block_fmu

    work = sanitizer_work / f"block-{kind}-{scenario}-fmi{fmi}"
    work.mkdir()
    exe = build_fuzzer(build_block_fmu(kind, load(scenario), int(fmi)), fmi, work)
    n = min(_sequences(), 2000)  # each sequence of the force FMU runs the solver: a share of the plant's count
    status, out, summary = run_fuzzer(exe, seed=16, sequences=n)
    print(out[-2000:])
    assert summary, out[-4000:]
    assert status == 0 and summary["failures"] == 0, out[-20000:]
    assert summary["sequences"] == n and summary["calls"] > 10 * n


@pytest.mark.slow
def test_the_fuzzer_reports_a_sanitizer_finding_with_a_minimal_reproducer(plant_fmu, sanitizer_work):
    """The suite can fail: a wrapper with a planted float-to-integer overflow (the pre-issue-12 sub-step
    count) gives a UBSan report, a non-zero status and a short reproducer ending in the bad doStep."""
    import zipfile

    fmu = plant_fmu("lightweight", "2")
    work = sanitizer_work / "planted"
    work.mkdir()
    planted = work / "planted.fmu"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(planted, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "sources/core.c":
                text = data.decode()
                marker = "    n_sub = ceil(h / hmax - 1e-9);"
                assert marker in text
                data = text.replace(marker, marker + "\n    if ((long)n_sub == 42) return CORE_ERROR;").encode()
            dst.writestr(item, data)
    exe = build_fuzzer(planted, "2", work)
    status, out, summary = run_fuzzer(exe, seed=12, sequences=200, extra=("--max-reported", "1"))
    assert status == 1 and summary["failures"] >= 1, out[-4000:]
    assert "is outside the range of representable values" in out
    reproducer = out[out.index("minimal reproducer"):]
    calls = [line for line in reproducer[:reproducer.index("  -> ")].splitlines() if line.startswith("> ")]
    assert 1 <= len(calls) <= 6 and calls[-1].startswith("> do_step"), reproducer[:3000]


@pytest.mark.slow
def test_fmi_test_cases_pass_on_sanitizer_builds(sanitizer_work):
    """The FMI 2 and FMI 3 test files (and the hardening tests) with every plant FMU built with
    ASan + UBSan (float-cast-overflow included): an error report ends the pytest process non-zero."""
    import subprocess

    from sanitize import FMI_TEST_FILES, sanitized_pytest_env

    root = Path(__file__).resolve().parents[1]
    env = sanitized_pytest_env(sanitizer_work, sanitizer_work / "cache")
    # fmpy's cmake rebuilds from sources use their own flags: nothing to sanitize there. The CI share
    # leaves out the distributed-arm cases (one sanitizer build less per FMI version; the fuzzer covers
    # that model) and the 15.7 s drift run; TENTACLE_SANITIZE_ALL=1 runs them all.
    select = "not rebuild" if _all_cases() else "not rebuild and not distributed and not drift"
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "sanitized_build", "-p", "no:cacheprovider",
                           "-k", select, *FMI_TEST_FILES],
                          cwd=root, env=env, capture_output=True, text=True, timeout=1500)
    tail = (proc.stdout + proc.stderr)[-6000:]
    assert proc.returncode == 0, tail
    assert " passed" in proc.stdout and " failed" not in proc.stdout, tail
