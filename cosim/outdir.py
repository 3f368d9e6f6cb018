"""The output directory of a run: written as a whole, by one run at a time.

Policy (also in the README)
---------------------------
- A run writes into a fresh temporary directory beside ``--out``
  (``.NAME.tmp-PID-XXXX`` in the parent of ``NAME``). When everything is
  written, a ``manifest.json`` listing every file (size and SHA-256) is added
  and the directory is renamed into place: ``--out`` holds either nothing new
  or one complete run.
- ``--out`` that does not exist or is an empty directory becomes the run.
  ``--out`` that holds an earlier run (every file in it is listed in its
  ``manifest.json``) is replaced as a whole, after the new run is complete
  (an atomic exchange where the system has one, ``renameat2``).
- ``--out`` that holds anything else (files no run listed: the user's own,
  or the results of a version without manifests) is refused before anything
  runs, naming the files: a run never deletes or overwrites files it did not
  write. ``--out`` that is a file, or whose parent cannot be written, is
  refused the same way.
- One run at a time per ``--out``: the lock file ``.NAME.lock`` beside it
  holds the owner's pid, host and process start time. A second run is refused
  while the owner lives; a lock whose owner is gone (killed) is stale and is
  taken over, and that owner's temporary directories are removed.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import os
import shutil
import socket
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

from fmu_plant.cache import file_sha256

MANIFEST = "manifest.json"
_SHOWN = 4  # file names quoted in an error


class OutputError(ValueError):
    """The output directory cannot be used for a run."""


def _absolute(out: Path) -> Path:
    """``out`` with symbolic links resolved: a link to a run directory stays a link, the run is replaced."""
    return Path(os.path.realpath(out))


def _files(directory: Path) -> list[str]:
    """Every file below ``directory`` (relative POSIX paths, sorted)."""
    return sorted(p.relative_to(directory).as_posix() for p in directory.rglob("*") if not p.is_dir())


def _listing(names: list[str]) -> str:
    more = f", +{len(names) - _SHOWN} more" if len(names) > _SHOWN else ""
    return ", ".join(names[:_SHOWN]) + more


def read_manifest(directory: Path) -> dict[str, Any] | None:
    """The manifest of the run in ``directory``, or None when it has none (or an unreadable one)."""
    try:
        manifest = json.loads((Path(directory) / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    return manifest if isinstance(manifest, dict) and isinstance(manifest.get("files"), dict) else None


def foreign_files(directory: Path) -> list[str]:
    """Files in ``directory`` that its manifest does not list (all of them without a manifest)."""
    manifest = read_manifest(directory)
    listed = set(manifest["files"]) | {MANIFEST} if manifest else set()
    return [name for name in _files(directory) if name not in listed]


def write_manifest(directory: Path, run_id: str, command: str = "run") -> dict[str, Any]:
    """List every file of ``directory`` with its size and SHA-256 in ``directory/manifest.json``."""
    from cosim.recorder import write_json

    directory = Path(directory)
    files = {name: {"bytes": (directory / name).stat().st_size, "sha256": file_sha256(directory / name)}
             for name in _files(directory) if name != MANIFEST}
    manifest = {"written_by": f"tentacle-cosim {command}", "run_id": run_id, "files": files}
    write_json(directory / MANIFEST, manifest)
    return manifest


def check_run(directory: Path, derived: tuple[str, ...] = ()) -> None:
    """Refuse a directory that is not one consistent run: files missing, changed or not listed.

    Files whose names start with one of ``derived`` (figures, rendered again by
    ``plot``) may differ from the manifest.

    Raises
    ------
    OutputError
        Naming the files, or saying the directory has no manifest.
    """
    directory = Path(directory)
    manifest = read_manifest(directory)
    if manifest is None:
        raise OutputError(f"{directory}: expected a directory written by 'tentacle-cosim run' "
                          f"(with a {MANIFEST}), found none")
    changed = []
    for name, entry in manifest["files"].items():
        if name.startswith(derived):
            continue
        path = directory / name
        if not path.is_file() or path.stat().st_size != entry.get("bytes") or file_sha256(path) != entry.get("sha256"):
            changed.append(name)
    foreign = [name for name in foreign_files(directory) if not name.startswith(derived)]
    if changed or foreign:
        parts = ([f"missing or changed since the run: {_listing(changed)}"] if changed else []) + (
            [f"not from the run: {_listing(foreign)}"] if foreign else [])
        raise OutputError(f"{directory}: files from different runs ({'; '.join(parts)}); run again into a new "
                          "--out")


def remove_temporaries(directory: Path) -> None:
    """Delete the hidden temporary files (``.name.XXXX``) an interrupted write may leave in ``directory``."""
    for path in Path(directory).rglob(".*"):
        if path.is_file():
            path.unlink(missing_ok=True)


# -- the lock ------------------------------------------------------------------------------


def _start_time(pid: int) -> str | None:
    """The start time of process ``pid`` (Linux ``/proc``; None elsewhere): a reused pid differs."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rpartition(")")[2].split()[19]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class DirectoryLock:
    """``.NAME.lock`` beside ``target``: one writer at a time, stale locks of dead owners taken over."""

    def __init__(self, target: Path) -> None:
        self.target = target
        self.path = target.with_name(f".{target.name}.lock")
        self.held = False

    def _owner(self, path: Path) -> dict[str, Any] | None:
        try:
            owner = json.loads(path.read_text())
        except (OSError, ValueError):
            return None
        return owner if isinstance(owner, dict) else None

    def _stale(self, owner: dict[str, Any] | None) -> bool:
        if owner is None:  # unreadable: a writer died between creating and filling it (it is filled atomically)
            return True
        if owner.get("host") != socket.gethostname():
            return False  # cannot tell: the owner runs on another machine
        pid = owner.get("pid")
        if not isinstance(pid, int) or not _alive(pid):
            return True
        started = owner.get("started")
        return started is not None and _start_time(pid) not in (None, started)

    def acquire(self, label: str) -> None:
        me = {"pid": os.getpid(), "host": socket.gethostname(), "started": _start_time(os.getpid()),
              "since": time.strftime("%Y-%m-%dT%H:%M:%S")}
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{self.target.name}.lock-", dir=self.path.parent)
        except OSError as exc:
            raise OutputError(f"{label}: cannot write in {self.path.parent} ({exc.strerror or exc}); choose "
                              "another --out") from None
        with os.fdopen(fd, "w") as f:
            json.dump(me, f)
        try:
            for _ in range(5):
                try:
                    os.link(tmp, self.path)  # atomic: fails if the lock exists, and it is never half-written
                    self.held = True
                    return
                except FileExistsError:
                    pass
                owner = self._owner(self.path)
                if not self._stale(owner):
                    who = f"pid {owner.get('pid')} on {owner.get('host')}" if owner else "another process"
                    raise OutputError(f"{label}: another run ({who}) is writing it (lock {self.path}); wait for "
                                      "it to finish or choose another --out")
                self._take_over_stale(owner)
            raise OutputError(f"{label}: could not take the lock {self.path}; try again")
        finally:
            os.unlink(tmp)

    def _take_over_stale(self, owner: dict[str, Any] | None) -> None:
        """Move the stale lock aside; put it back if it turned out to be a fresh one of another run."""
        aside = self.path.with_name(f"{self.path.name}.stale-{os.getpid()}-{uuid.uuid4().hex[:6]}")
        try:
            os.rename(self.path, aside)
        except FileNotFoundError:
            return  # someone else removed it; try again
        if self._owner(aside) != owner:  # another run took it over meanwhile: give it back
            try:
                os.link(aside, self.path)
            except FileExistsError:
                pass
        os.unlink(aside)

    def release(self) -> None:
        if self.held:
            self.held = False
            owner = self._owner(self.path)
            if owner and owner.get("pid") == os.getpid():
                self.path.unlink(missing_ok=True)


# -- the run directory ------------------------------------------------------------------------


_RENAME_EXCHANGE, _AT_FDCWD = 2, -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap ``a`` and ``b`` atomically (Linux ``renameat2``); False where the system cannot."""
    name = ctypes.util.find_library("c")
    try:
        renameat2 = ctypes.CDLL(name, use_errno=True).renameat2
    except (OSError, AttributeError, TypeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    errno = ctypes.get_errno()
    if errno in (22, 38, 95):  # EINVAL, ENOSYS, EOPNOTSUPP: not supported here
        return False
    raise OSError(errno, os.strerror(errno), str(b))


class RunDirectory:
    """A run's output directory, written in a temporary directory and renamed into place as a whole.

    Use as a context manager: entering checks ``out``, takes the lock and makes the
    temporary directory :attr:`path`; :meth:`commit` puts it in place; leaving
    without a commit removes it. The lock is released on every path.

    Parameters
    ----------
    out : Path
        The ``--out`` directory.
    option : str
        How ``out`` is named in errors (``--out``).
    """

    def __init__(self, out: Path, option: str = "--out") -> None:
        self.out = Path(out)
        self.target = _absolute(self.out)
        self.label = f"{option} {self.out}"
        self.lock = DirectoryLock(self.target)
        self.path: Path | None = None
        self.run_id = uuid.uuid4().hex
        self.committed = False

    def _check_target(self) -> None:
        if self.target.exists() and not self.target.is_dir():
            raise OutputError(f"{self.label}: expected a directory, got an existing file")
        blocker = next((p for p in self.target.parents if p.exists()), None)
        if blocker is not None and not blocker.is_dir():
            raise OutputError(f"{self.label}: cannot be made, {blocker} is a file; choose another --out")
        if self.target.is_dir():
            foreign = foreign_files(self.target)
            if foreign:
                raise OutputError(
                    f"{self.label}: holds files no tentacle-cosim run listed in a {MANIFEST} ({_listing(foreign)}); "
                    "a run replaces only a directory a run wrote: choose another --out or remove them")

    def __enter__(self) -> RunDirectory:
        self._check_target()
        parent = self.target.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self.lock.acquire(self.label)
        except OSError as exc:
            raise OutputError(f"{self.label}: cannot write in {parent} ({exc.strerror or exc}); choose another --out"
                              ) from exc
        try:
            self._check_target()  # again, now that no other run can change it
            self._remove_stale()
            self.path = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.tmp-{os.getpid()}-", dir=parent))
            os.chmod(self.path, 0o777 & ~_umask())  # mkdtemp makes 0700; a run directory is meant to be shared
        except BaseException:
            self.lock.release()
            raise
        return self

    def _remove_stale(self) -> None:
        """Temporary directories of earlier runs on this --out (we hold the lock: their owners are gone)."""
        for pattern in (f".{self.target.name}.tmp-*", f".{self.target.name}.old-*"):
            for path in self.target.parent.glob(pattern):
                shutil.rmtree(path, ignore_errors=True)

    def commit(self) -> None:
        """Write the manifest and put the run in place of ``out`` (an earlier run is replaced as a whole)."""
        if self.path is None:
            raise RuntimeError("RunDirectory.commit(): expected to be inside the context")
        remove_temporaries(self.path)
        write_manifest(self.path, self.run_id)
        if self.target.is_dir() and any(self.target.iterdir()):
            foreign = foreign_files(self.target)
            if foreign:  # changed while the run was going on: keep the new run beside it
                kept = self.target.with_name(f"{self.target.name}-{self.run_id[:8]}")
                os.rename(self.path, kept)
                self.committed = True
                raise OutputError(f"{self.label}: files no run wrote appeared during the run ({_listing(foreign)}); "
                                  f"the run is in {kept} instead")
            if _exchange(self.path, self.target):
                shutil.rmtree(self.path, ignore_errors=True)  # the earlier run, now at the temporary name
            else:
                old = self.target.with_name(f".{self.target.name}.old-{os.getpid()}-{self.run_id[:6]}")
                os.rename(self.target, old)
                os.rename(self.path, self.target)
                shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(self.path, self.target)  # replaces an empty directory
        self.committed = True

    def __exit__(self, *exc: object) -> None:
        try:
            if not self.committed and self.path is not None:
                shutil.rmtree(self.path, ignore_errors=True)
        finally:
            self.lock.release()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
