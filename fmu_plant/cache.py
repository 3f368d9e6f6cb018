"""Where build products go: a per-user cache directory, never the repository.

The location is ``$TENTACLE_COSIM_CACHE`` if set, else
``$XDG_CACHE_HOME/tentacle-cosim``, else ``~/.cache/tentacle-cosim``.
Entries are keyed by a hash of everything that determines their content, so
an identical request reuses the entry and a changed model gets a new one.

Integrity: next to every entry ``NAME`` lies ``NAME.sha256`` (its size and
SHA-256, written when the entry is made). An entry is verified against it when
it is used (:func:`entry_valid`); a truncated or corrupt entry is reported in
one line on stderr, removed and rebuilt. An entry without a record (made by an
older version) is checked by its structure (a zip archive's CRCs, an ELF
file's extent) and then recorded.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import zipfile
from collections.abc import Iterable
from pathlib import Path

# Status lines on the toolchain's logger (printed on a terminal by the CLI; see cosim.progress).
_log = logging.getLogger("tentacle_cosim.build")

RECORD_SUFFIX = ".sha256"


class BuildError(RuntimeError):
    """The C compiler (or another build step) failed."""


class CacheError(RuntimeError):
    """The build cache cannot be used (not writable)."""


def cache_root() -> Path:
    env = os.environ.get("TENTACLE_COSIM_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "tentacle-cosim"


def content_key(parts: Iterable[str | bytes]) -> str:
    """SHA-256 (first 20 hex digits) over the given parts, order-sensitive."""
    h = hashlib.sha256()
    for part in parts:
        data = part.encode() if isinstance(part, str) else part
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)
    return h.hexdigest()[:20]


def compiler() -> str:
    """The C compiler: ``$CC`` or ``cc``/``gcc`` from the PATH."""
    for candidate in (os.environ.get("CC"), "cc", "gcc"):
        if candidate and shutil.which(candidate):
            return candidate
    raise BuildError("no C compiler found: expected $CC, cc or gcc on the PATH")


# Symbols of a library built with ``hidden=True``: only what the sources mark
# visibility("default") (the FMI headers do for the fmi2*/fmi3* entry points) is
# exported, CasADi's export macro is emptied, and -Bsymbolic binds the exported
# functions' own calls inside the library even when another library loaded with
# RTLD_GLOBAL exports the same names.
HIDDEN_FLAGS = ("-fvisibility=hidden", "-DCASADI_SYMBOL_EXPORT=", "-Wl,-Bsymbolic")


def compile_flags(opt: str = "-O2", *, hidden: bool = False, extra_flags: Iterable[str] = ()) -> list[str]:
    """The compiler flags of :func:`compile_shared` (part of the cache keys of what it builds)."""
    flags = [opt, "-shared", "-fPIC", "-std=c99"]
    flags += list(HIDDEN_FLAGS) if hidden else ["-fvisibility=default"]
    return flags + list(extra_flags)


def compile_shared(
    sources: list[Path],
    output: Path,
    include_dirs: Iterable[Path] = (),
    opt: str = "-O2",
    *,
    hidden: bool = False,
    extra_flags: Iterable[str] = (),
) -> None:
    """Compile C ``sources`` into the shared library ``output`` (written atomically).

    ``hidden=True`` exports only the symbols the sources declare with default
    visibility (see ``HIDDEN_FLAGS``); the default exports every external symbol,
    which ctypes-loaded CasADi functions need. ``extra_flags`` go to the compiler
    after the others (sanitizers, coverage).
    """
    output.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=output.parent)
    os.close(fd)
    cmd = [compiler(), *compile_flags(opt, hidden=hidden, extra_flags=extra_flags)]
    cmd += [f"-I{d}" for d in include_dirs]
    cmd += [str(s) for s in sources] + ["-o", tmp, "-lm"]
    kib = sum(Path(s).stat().st_size for s in sources) / 1024
    _log.info("compiling %s (%.0f KiB of C) ...", output.name, kib)
    started = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True)
    except BaseException:  # interrupted: leave no temporary file in the cache
        os.unlink(tmp)
        raise
    if proc.returncode != 0:
        os.unlink(tmp)
        raise BuildError(f"C compilation failed ({' '.join(cmd)}):\n{proc.stderr}")
    os.replace(tmp, output)
    _log.info("compiled %s in %.1f s", output.name, time.perf_counter() - started)
    if _in_cache(output):
        record_entry(output)


def cached_library(kind: str, name: str, sources: Iterable[Path], include_dirs: Iterable[Path] = (), *,
                   extra_flags: Iterable[str] = (), key_parts: Iterable[str | bytes] = ()) -> Path:
    """The shared library of C ``sources`` in the cache (``KIND/NAME-KEY.so``), compiled when absent or corrupt.

    The key covers the sources' bytes, ``key_parts`` (headers they include, a
    version tag) and the compiler flags.
    """
    sources, extra_flags = [Path(s) for s in sources], tuple(extra_flags)
    key = content_key([*(s.read_bytes() for s in sources), *key_parts, *compile_flags(extra_flags=extra_flags)])
    path = cache_root() / kind / f"{name}-{key}.so"
    if not entry_valid(path):
        compile_shared(sources, path, include_dirs, extra_flags=extra_flags)
    return path


# -- entries: integrity -------------------------------------------------------------


def copy_out(entry: Path, output: Path) -> Path:
    """Copy a cache ``entry`` to ``output`` through a temporary file and a rename (no half-written file)."""
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    part = output.with_name(f".{output.name}.{os.getpid()}.part")
    try:
        shutil.copyfile(entry, part)
        os.replace(part, output)
    except BaseException:
        part.unlink(missing_ok=True)
        raise
    return output


def check_writable() -> Path:
    """The cache root, created if needed; a cache that cannot be written is one clear error.

    Raises
    ------
    CacheError
        Naming the directory and ``TENTACLE_COSIM_CACHE``.
    """
    root = cache_root()
    try:
        root.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=root)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise CacheError(f"build cache {root}: not writable ({exc.strerror or exc}); set TENTACLE_COSIM_CACHE "
                         "to a writable directory") from None
    return root


def _in_cache(path: Path) -> bool:
    try:
        Path(path).resolve().relative_to(cache_root().resolve())
    except ValueError:
        return False
    return True


def _record_path(path: Path) -> Path:
    return path.with_name(path.name + RECORD_SUFFIX)


def file_sha256(path: Path) -> str:
    """SHA-256 (hex) of a file's content, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def record_entry(path: Path) -> None:
    """Write ``path``'s size and SHA-256 next to it (atomically); best effort on a read-only cache."""
    path = Path(path)
    record = _record_path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{record.name}.", dir=path.parent)
        with os.fdopen(fd, "w") as f:
            f.write(f"{path.stat().st_size} {file_sha256(path)}\n")
        os.replace(tmp, record)
    except OSError:
        pass


def _structure_problem(path: Path) -> str | None:
    """What is wrong with an unrecorded entry by its structure (None: looks whole)."""
    size = path.stat().st_size
    if size == 0:
        return "empty file"
    if path.suffix == ".json":
        try:
            json.loads(path.read_text())
        except (ValueError, UnicodeDecodeError) as exc:
            return f"not valid JSON ({exc})"
        return None
    if path.suffix == ".fmu":
        try:
            with zipfile.ZipFile(path) as z:
                bad = z.testzip()
                if "modelDescription.xml" not in z.namelist():
                    return "no modelDescription.xml"
        except (zipfile.BadZipFile, OSError, EOFError) as exc:
            return f"not a valid zip archive ({exc})"
        return f"CRC error in {bad}" if bad else None
    with open(path, "rb") as f:
        head = f.read(64)
    if head[:4] != b"\x7fELF":
        return None if sys.platform in ("darwin", "win32") else "not an ELF shared library"
    bits64, order = head[4] == 2, "<" if head[5] == 1 else ">"
    if len(head) < (64 if bits64 else 52):
        return "truncated ELF header"
    shoff, = struct.unpack_from(order + ("Q" if bits64 else "I"), head, 0x28 if bits64 else 0x20)
    shentsize, shnum = struct.unpack_from(order + "HH", head, 0x3A if bits64 else 0x2E)
    end = shoff + shentsize * shnum
    return f"truncated: {size} bytes, its ELF section table ends at {end}" if end > size else None


def entry_valid(path: Path) -> bool:
    """True when the cache entry ``path`` exists and is intact; a corrupt one is reported and removed.

    An intact entry without a record gets one.
    """
    path = Path(path)
    if not path.is_file():
        return False
    record = _record_path(path)
    problem = None
    try:
        if record.is_file():
            fields = record.read_text().split()
            size = path.stat().st_size
            if len(fields) != 2 or not fields[0].isdigit():
                problem = f"unreadable record {record.name}"
            elif int(fields[0]) != size:
                problem = f"{size} bytes, expected {fields[0]}"
            elif file_sha256(path) != fields[1]:
                problem = "content does not match its SHA-256"
        else:
            problem = _structure_problem(path)
            if problem is None:
                record_entry(path)
    except OSError as exc:
        problem = f"unreadable ({exc.strerror or exc})"
    if problem is None:
        return True
    print(f"tentacle-cosim: build cache entry {path} is corrupt ({problem}); rebuilding it", file=sys.stderr)
    for p in (path, record):
        try:
            p.unlink(missing_ok=True)
        except OSError as exc:
            raise CacheError(f"build cache entry {p}: corrupt and cannot be removed ({exc.strerror or exc}); "
                             "remove it or set TENTACLE_COSIM_CACHE to another directory") from None
    return False


def verify_entries(kind: str) -> None:
    """Verify every entry of the cache's ``kind`` directory (``functions``, ``fmu``); corrupt ones are removed."""
    directory = cache_root() / kind
    if directory.is_dir():
        for path in sorted(directory.iterdir()):
            if path.is_file() and not path.name.startswith(".") and path.suffix in (".so", ".dylib", ".dll", ".fmu"):
                entry_valid(path)


# -- small computed values (JSON) ----------------------------------------------------


def load_json_entry(path: Path) -> object | None:
    """The value stored in the cache entry ``path`` (JSON), or None when absent or corrupt (then removed)."""
    path = Path(path)
    if not entry_valid(path):
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None


def store_json_entry(path: Path, value: object) -> None:
    """Write ``value`` as JSON into the cache entry ``path`` and record it, atomically; best effort.

    Floats are written by ``repr`` (they read back bit for bit). A cache that
    cannot be written leaves the value uncached: it is computed again next time.
    """
    path = Path(path)
    text = json.dumps(value, allow_nan=False)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        try:
            with os.fdopen(fd, "w") as f:
                f.write(text)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError:
        return
    record_entry(path)
