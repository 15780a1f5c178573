"""A run owns its output directory, and every reader can tell a partial run.

`claim(path)` checks the path (a usable directory, or one that can be made), takes an exclusive
lock on DIR/.lock (`fcntl.flock`, held by the open file for the whole run, released by the kernel
even after SIGKILL) and refuses a directory another run is using: `RunDirectoryError`, naming the
path and the other run's process id. The run then writes run.json with ``"status": "running"``
first and its final status at the end, so a directory whose run.json still says "running" and
whose lock is free was left by a run that was killed (SIGKILL, power loss).

`run_state(directory)` is what readers (plot, analyze lyapunov, replay) ask: "complete", "running"
(locked by a live run), "incomplete" (killed), or "unknown" (no run.json: not written by
`biped-cosim run`), with a sentence to print.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
from dataclasses import dataclass
from pathlib import Path

LOCK_FILE = ".lock"
RUN_FILE = "run.json"
SUMMARY_FILE = "summary.json"


class RunDirectoryError(Exception):
    """The output directory cannot be used; the message names the path and why."""


class RunDirectory:
    """An output directory claimed by this process (see `claim`); `release()` at the end."""

    def __init__(self, path: Path, lock_file):
        self.path = path
        self._lock_file = lock_file

    def release(self) -> None:
        if self._lock_file is not None:
            try:
                fcntl.flock(self._lock_file, fcntl.LOCK_UN)
            finally:
                self._lock_file.close()
                self._lock_file = None


def check_output_path(out) -> Path:
    """The output directory as a Path, or RunDirectoryError naming it (empty, a file, under a
    file, not writable)."""
    if out is None or str(out).strip() == "":
        raise RunDirectoryError('--out needs a directory, got "" (use --out . for the current '
                                "directory)")
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise RunDirectoryError(f"--out {path}: exists and is not a directory")
    existing = path
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise RunDirectoryError(f"--out {path}: {existing} is a file, not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise RunDirectoryError(f"--out {path}: {existing} is not writable")
    return path


def claim(out) -> RunDirectory:
    """Make and lock the output directory; RunDirectoryError if it is unusable or in use."""
    path = check_output_path(out)
    try:
        path.mkdir(parents=True, exist_ok=True)
        lock_file = open(path / LOCK_FILE, "a+", encoding="utf-8")
    except OSError as error:
        raise RunDirectoryError(f"--out {path}: {error.strerror or error}") from None
    try:
        fcntl.flock(lock_file, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as error:
        lock_file.seek(0)
        owner = lock_file.read().strip() or "unknown"
        lock_file.close()
        if error.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            raise RunDirectoryError(f"--out {path}: another run (process {owner}) is writing "
                                    "there; wait for it or choose another directory") from None
        raise RunDirectoryError(f"--out {path}: cannot lock it: {error.strerror}") from None
    try:
        lock_file.seek(0)
        lock_file.truncate()
        lock_file.write(f"{os.getpid()}\n")
        lock_file.flush()
    except OSError as error:  # a disk with no byte free
        with contextlib.suppress(OSError):  # its buffered pid cannot be flushed either
            lock_file.close()
        raise RunDirectoryError(f"--out {path}: cannot write {path / LOCK_FILE}: "
                                f"{error.strerror or error}") from None
    return RunDirectory(path, lock_file)


def is_locked(directory: Path) -> bool:
    """A live run holds the directory's lock."""
    try:
        with open(Path(directory) / LOCK_FILE, "r", encoding="utf-8") as handle:
            try:
                fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except OSError:
                return True
            fcntl.flock(handle, fcntl.LOCK_UN)
    except OSError:
        return False
    return False


@dataclass(frozen=True)
class RunState:
    """What a reader should know about a run directory before using it."""

    state: str          # complete | running | incomplete | unknown
    status: str | None  # the run's status (summary.json, else run.json)
    message: str | None  # a sentence to print when the run is not complete

    @property
    def partial(self) -> bool:
        return self.state in ("running", "incomplete")


def _read_json(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def run_state(directory) -> RunState:
    """Complete, running, incomplete (killed) or unknown: from run.json, summary.json, the lock."""
    directory = Path(directory)
    run = _read_json(directory / RUN_FILE)
    summary = _read_json(directory / SUMMARY_FILE)
    status = run.get("status") if run else None
    if run is None:
        return RunState("unknown", summary.get("status") if summary else None, None)
    if status == "running":
        if is_locked(directory):
            return RunState("running", status, f"{directory}: the run is still going (its "
                            "results.csv is growing); this reads what is there so far")
        return RunState("incomplete", status, f"{directory}: the run did not finish (killed: "
                        "run.json still says \"running\" and there is no final summary.json); "
                        "this reads the rows it wrote")
    final = summary.get("status") if summary else status
    if final in ("interrupted", "error"):
        return RunState("complete", final, f"{directory}: the run ended {final}; its results "
                        "are partial")
    return RunState("complete", final, None)
