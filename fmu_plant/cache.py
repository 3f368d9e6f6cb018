"""Where build products go: a per-user cache directory, never the repository.

The location is ``$TENTACLE_COSIM_CACHE`` if set, else
``$XDG_CACHE_HOME/tentacle-cosim``, else ``~/.cache/tentacle-cosim``.
Entries are keyed by a hash of everything that determines their content, so
an identical request reuses the entry and a changed model gets a new one.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterable
from pathlib import Path


class BuildError(RuntimeError):
    """The C compiler (or another build step) failed."""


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
    cmd = [compiler(), opt, "-shared", "-fPIC", "-std=c99"]
    cmd += list(HIDDEN_FLAGS) if hidden else ["-fvisibility=default"]
    cmd += list(extra_flags)
    cmd += [f"-I{d}" for d in include_dirs]
    cmd += [str(s) for s in sources] + ["-o", tmp, "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        os.unlink(tmp)
        raise BuildError(f"C compilation failed ({' '.join(cmd)}):\n{proc.stderr}")
    os.replace(tmp, output)
