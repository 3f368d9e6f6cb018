"""Build and run the call-sequence fuzzer (fmu_fuzz.c) on a plant FMU's own sources.

Used by tests/test_fmu_fuzz.py; also a command line for longer runs and the coverage figure::

    python tests/fuzz/sanitize.py --fmi 2 --arm-model lightweight --sequences 100000
    python tests/fuzz/sanitize.py --fmi 3 --arm-model distributed --coverage   # gcov line coverage

The FMU's sources (the generated model, core.c, core_common.c and the FMI wrapper, as shipped in ``sources/``)
are compiled together with the fuzzer, with ``SANITIZE_FLAGS`` (or ``COVERAGE_FLAGS``).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SANITIZE_FLAGS = ("-O1", "-g", "-fno-omit-frame-pointer", "-fsanitize=address,undefined,float-cast-overflow",
                  "-fno-sanitize-recover=all")
COVERAGE_FLAGS = ("-O0", "-g", "--coverage")
STRICT_FLAGS = ("-Wall", "-Wextra", "-Werror")
# LeakSanitizer on (the FMU states held at FreeInstance); every report ends the child with status 1.
SANITIZER_ENV = {"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0:exitcode=1",
                 "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1"}
SUMMARY = re.compile(r"^fuzz: fmi(\d) sequences=(\d+) calls=(\d+) failures=(\d+) seconds=([\d.]+)$", re.M)


class FuzzBuildError(RuntimeError):
    """The fuzzer or the FMU sources did not compile."""


def compiler() -> str:
    for candidate in (os.environ.get("CC"), "cc", "gcc"):
        if candidate and shutil.which(candidate):
            return candidate
    raise FuzzBuildError("no C compiler found: expected $CC, cc or gcc on the PATH")


def sanitizers_available(work: Path) -> bool:
    """Whether the compiler can build and run a program with ``SANITIZE_FLAGS``."""
    work.mkdir(parents=True, exist_ok=True)
    src, exe = work / "probe.c", work / "probe"
    src.write_text("#include <stdlib.h>\nint main(void) { double d = 1.0; return (int)d - 1; }\n")
    proc = subprocess.run([compiler(), *SANITIZE_FLAGS, str(src), "-o", str(exe)], capture_output=True)
    return proc.returncode == 0 and subprocess.run([str(exe)], capture_output=True).returncode == 0


def _run(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise FuzzBuildError(f"{' '.join(cmd)} failed:\n{proc.stderr[-4000:]}")


def build_fuzzer(fmu: Path, fmi: str, work: Path, flags: tuple[str, ...] = SANITIZE_FLAGS) -> Path:
    """Compile fmu_fuzz.c with the FMU's sources into ``work/fmu_fuzz``; return the executable."""
    from fmu_plant.build import fmi_include_dir

    if fmi not in ("2", "3"):
        raise ValueError(f"fmi: expected '2' or '3', got {fmi!r}")
    src = work / "sources"
    if src.exists():
        shutil.rmtree(src)
    with zipfile.ZipFile(fmu) as z:
        for name in z.namelist():
            if name.startswith("sources/"):
                z.extract(name, work)
    cc = compiler()
    inc = [f"-I{src}", f"-I{fmi_include_dir(fmi)}"]
    base = [cc, "-std=c99", *flags, *inc]
    objects = []
    # The CasADi-generated model keeps its own warnings; our C (wrapper, core, data, fuzzer) must have none.
    for name, strict in (("model_functions.c", False), ("model_data.c", True), ("core.c", True),
                         ("core_common.c", True), (f"fmi{fmi}_wrapper.c", True)):
        obj = work / (name[:-2] + ".o")
        if name == "model_functions.c":  # the same for both FMI versions of a model: compiled once
            key = hashlib.sha256((src / name).read_bytes() + repr(flags).encode()).hexdigest()[:16]
            shared = work.parent / f"model_functions-{key}.o"
            if not shared.exists():
                _run([*base, "-c", str(src / name), "-o", str(obj)])
                os.replace(obj, shared)
            objects.append(str(shared))
            continue
        _run([*base, *(STRICT_FLAGS if strict else ()), "-c", str(src / name), "-o", str(obj)])
        objects.append(str(obj))
    fuzz_obj = work / "fmu_fuzz.o"
    _run([*base, *STRICT_FLAGS, f"-DFUZZ_FMI={fmi}", "-c", str(HERE / "fmu_fuzz.c"), "-o", str(fuzz_obj)])
    exe = work / "fmu_fuzz"
    _run([cc, *flags, str(fuzz_obj), *objects, "-lm", "-o", str(exe)])
    return exe


def run_fuzzer(exe: Path, seed: int, sequences: int, *, timeout_per_sequence: int = 20,
               max_seconds: float = 0.0, extra: tuple[str, ...] = ()) -> tuple[int, str, dict[str, float]]:
    """Run the fuzzer; return its exit status, its output and the parsed summary line."""
    env = {**os.environ, **SANITIZER_ENV}
    cmd = [str(exe), "--seed", str(seed), "--sequences", str(sequences), "--timeout", str(timeout_per_sequence),
           "--max-seconds", str(max_seconds), *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=exe.parent)
    out = proc.stdout + proc.stderr
    m = SUMMARY.search(out)
    summary = {} if m is None else {"fmi": int(m[1]), "sequences": int(m[2]), "calls": int(m[3]),
                                     "failures": int(m[4]), "seconds": float(m[5])}
    return proc.returncode, out, summary


# The Python test files whose FMI calls run on sanitizer builds of the FMU (tests/test_fmu_fuzz.py).
FMI_TEST_FILES = ("tests/test_fmu_plant.py", "tests/test_fmi3.py", "tests/test_fmu_hardening.py")


def sanitized_pytest_env(work: Path, cache: Path) -> dict[str, str]:
    """Environment for a pytest process whose FMUs are sanitizer builds (``-p sanitized_build``).

    libasan is preloaded (the Python interpreter is not instrumented), after a shim that drops
    RTLD_DEEPBIND from CasADi's plugin dlopen calls (the sanitizer runtime refuses that flag).
    Leak detection is off: the interpreter itself does not free everything at exit; the fuzzer
    checks the FMU for leaks.
    """
    shim = work / "nodeepbind.so"
    _run([compiler(), "-shared", "-fPIC", "-O1", str(HERE / "nodeepbind.c"), "-o", str(shim), "-ldl"])
    libasan = subprocess.run([compiler(), "-print-file-name=libasan.so"], capture_output=True, text=True,
                             check=True).stdout.strip()
    root = HERE.parents[1]
    return {**os.environ, "LD_PRELOAD": f"{shim} {libasan}", "TENTACLE_COSIM_CACHE": str(cache),
            "ASAN_OPTIONS": "detect_leaks=0:alloc_dealloc_mismatch=0:verify_asan_link_order=0",
            "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1",
            "PYTHONPATH": os.pathsep.join([str(root), str(HERE), os.environ.get("PYTHONPATH", "")])}


def gcov_line_coverage(work: Path, fmi: str) -> dict[str, str]:
    """``gcov`` line coverage of the cores and the wrapper after a run of a ``COVERAGE_FLAGS`` build."""
    result = {}
    for name in ("core.c", "core_common.c", f"fmi{fmi}_wrapper.c"):
        proc = subprocess.run(["gcov", "-n", "-o", str(work), str(work / "sources" / name)], capture_output=True,
                              text=True, cwd=work)
        m = re.search(rf"File '[^']*{re.escape(name)}'\nLines executed:([\d.]+%) of (\d+)", proc.stdout)
        result[name] = f"{m[1]} of {m[2]} lines" if m else proc.stdout[-500:]
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fmi", choices=["2", "3"], required=True)
    parser.add_argument("--arm-model", choices=["lightweight", "distributed"], default="lightweight")
    parser.add_argument("--segments", type=int, default=None, help="elements per arm (default 7 / 3)")
    parser.add_argument("--sequences", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--coverage", action="store_true", help="gcov build without sanitizers; print coverage")
    parser.add_argument("--work", type=Path, default=None, help="build directory (default: a temporary one)")
    args = parser.parse_args(argv)
    import tempfile

    from fmu_plant.build import build_fmu
    from fmu_plant.model import ModelSpec

    segments = args.segments or (7 if args.arm_model == "lightweight" else 3)
    fmu = build_fmu(ModelSpec(2, segments, args.arm_model), args.fmi).path
    work = args.work or Path(tempfile.mkdtemp(prefix="fmu-fuzz-"))
    exe = build_fuzzer(fmu, args.fmi, work, COVERAGE_FLAGS if args.coverage else SANITIZE_FLAGS)
    status, out, summary = run_fuzzer(exe, args.seed, args.sequences)
    print(out)
    if args.coverage:
        for name, figure in gcov_line_coverage(work, args.fmi).items():
            print(f"gcov {name}: {figure}")
    return status


if __name__ == "__main__":
    sys.exit(main())
