"""Compile CasADi Functions to C once and cache the shared libraries on disk.

The cache key (`cache_key`) is a hash of the function's CasADi serialization (a complete
description of it, from which the same C is generated), of the code generator's options, the
compiler, its flags and the CasADi version, so a changed OCP compiles anew and an unchanged one
loads at once, also in a new process (CI pays the compile time once per cache); the C source is
generated only for a compile (serializing costs about half of generating the C). Each entry
`NAME_KEY.so` has a record `NAME_KEY.so.sha256` (its size and SHA-256) and is verified against
it before it is loaded: a truncated or altered library (which would kill the process with
SIGBUS when loaded) is rebuilt, with a warning; so is a whole entry that does not load on this
machine (a cache shared with a machine of another CPU type or C library: the key does not name
the machine), once, with one warning, and the function stays interpreted if the rebuilt entry
does not load either. An entry is filled under a lock (`NAME_KEY.so.lock`, flock) and written
by atomic renames, so concurrent processes neither corrupt it nor compile it twice (a rebuild
after a load failure waits for, and uses, one that another process made). A compile is
announced on the run's progress line (`report_activity`); an interrupt ends it, the compiler's
children included (`run_compiler`).
The cache directory is ``$BIPED_NMPC_CACHE`` or ``$XDG_CACHE_HOME/biped-cosim/nmpc`` (default
``~/.cache/biped-cosim/nmpc``).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import shutil
import signal
import subprocess
import tempfile
import time
import warnings
from pathlib import Path

import casadi as ca

from biped_cosim.interface.component import report_activity

COMPILER = os.environ.get("CC", "gcc")
FLAGS = ("-O1", "-fPIC", "-shared")
#: the options of the C code generator (part of the cache key)
CODEGEN_OPTIONS = {"with_header": False}
#: compile times of this process (name -> seconds), for the benchmark's report
COMPILE_SECONDS: dict[str, float] = {}


def cache_directory() -> Path:
    if os.environ.get("BIPED_NMPC_CACHE"):
        return Path(os.environ["BIPED_NMPC_CACHE"])
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return base / "biped-cosim" / "nmpc"


def compiled(function: ca.Function) -> ca.Function:
    """`function` compiled to a shared library (cached), loaded as a CasADi external."""
    if shutil.which(COMPILER) is None:
        warnings.warn(f"jit: no C compiler ({COMPILER!r}); {function.name()} stays interpreted",
                      RuntimeWarning, stacklevel=2)
        return function
    name = function.name()
    directory = cache_directory()
    library = directory / f"{name}_{cache_key(function)}.so"
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with _entry_lock(library):
            if not verified(library) and not _build(function, library):
                return function
        seen = _identity(library)
        loaded = _load(name, library)
        if loaded is None:  # whole, but not loadable here: rebuilt once for this machine
            with _entry_lock(library):
                # unless a process that failed as this one did rebuilt it meanwhile
                replaced = _identity(library) != seen and verified(library)
                if not replaced and not _build(function, library):
                    return function
            loaded = _load(name, library, rebuilt=True)
    except OSError as error:
        warnings.warn(f"jit: the cache {directory} cannot be used ({error}); {name} stays "
                      "interpreted", RuntimeWarning, stacklevel=2)
        return function
    return function if loaded is None else loaded


def cache_key(function: ca.Function) -> str:
    """The cache key of `function`: a hash of its serialization (its name, inputs, outputs and
    every operation: the generated C is a function of it), of the code generator's options, of
    the compiler and its flags and of the CasADi version (which generates the C). Cheaper than
    generating the C source; a change in any of these that could change the library changes it."""
    digest = hashlib.sha256()
    for part in ("biped-cosim codegen key 2", repr(sorted(CODEGEN_OPTIONS.items())), COMPILER,
                 " ".join(FLAGS), ca.__version__, function.serialize()):
        digest.update(part.encode())
        digest.update(b"\0")
    return digest.hexdigest()[:20]


def _identity(path: Path) -> tuple[int, int]:
    """(inode, modification time in ns) of a file: a file renamed over it changes both."""
    status = path.stat()
    return status.st_ino, status.st_mtime_ns


def _load(name: str, library: Path, rebuilt: bool = False) -> ca.Function | None:
    """The cache entry loaded as a CasADi external, or None (with a warning) when it does not
    load: an entry whose record matches may still not load on this machine (a cache shared with
    a machine of another CPU type or C library). The caller then rebuilds it once; a rebuilt
    entry that does not load either leaves the function interpreted."""
    try:
        return ca.external(name, str(library))
    except RuntimeError as error:
        reason = _load_error(library, error)
        if rebuilt:
            warnings.warn(f"jit: the rebuilt library {library} does not load either ({reason}); "
                          f"{name} stays interpreted", RuntimeWarning, stacklevel=3)
        else:
            warnings.warn(f"jit: the cached library {library} does not load on this machine "
                          f"({reason}); rebuilding it", RuntimeWarning, stacklevel=3)
        return None


def _load_error(library: Path, error: Exception) -> str:
    """The loader's reason from CasADi's long message (its "Error code: PATH: reason" line for
    the entry's own path), else the message's first line."""
    marker = f"Error code: {library}: "
    for line in str(error).splitlines():
        if marker in line:
            return line.split(marker, 1)[1].strip()
    lines = str(error).strip().splitlines()
    return lines[0] if lines else type(error).__name__


def _record_path(library: Path) -> Path:
    return library.with_name(library.name + ".sha256")


def _digest(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def verified(library: Path) -> bool:
    """The cache entry is whole: its size and SHA-256 match the record written next to it.
    A missing entry is False; a damaged one (truncated, no record, another content) is False
    with a warning, and is rebuilt by the caller (loading it could kill the process: SIGBUS)."""
    record = _record_path(library)
    if not library.exists() and not record.exists():
        return False
    if not record.exists():
        warnings.warn(f"jit: the cached library {library} has no record of its size and hash "
                      f"({record.name}: an older cache, or a write cut short); rebuilding it",
                      RuntimeWarning, stacklevel=3)
        return False
    try:
        size_text, digest = record.read_text(encoding="ascii").split()
        whole = library.stat().st_size == int(size_text) and _digest(library) == digest
    except (OSError, ValueError):
        whole = False
    if not whole:
        warnings.warn(f"jit: the cached library {library} is damaged (its size or hash differs "
                      f"from {record.name}); rebuilding it", RuntimeWarning, stacklevel=3)
    return whole


def _build(function: ca.Function, library: Path) -> bool:
    """Generate `function`'s C source and compile it into the cache entry `library` (and its
    record), both by atomic renames of private files; False (with a warning) if the compiler
    fails. An interrupt (a signal's KeyboardInterrupt) ends the whole compile (`run_compiler`)
    and leaves no private file."""
    name = function.name()
    report_activity(f"compiling {name} to C (first run with this model; cached for the next "
                    "runs, about half a minute)")
    start = time.perf_counter()
    partial = library.with_name(f".{library.name}.{os.getpid()}.partial")
    record = _record_path(library)
    record_partial = record.with_name(f".{record.name}.{os.getpid()}.partial")
    try:
        with tempfile.TemporaryDirectory() as work:
            source = Path(work, f"{name}.c")
            generator = ca.CodeGenerator(source.name, dict(CODEGEN_OPTIONS))
            generator.add(function)
            generator.generate(work + os.sep)
            run_compiler([COMPILER, *FLAGS, "-o", str(partial), str(source), "-lm"], source.parent)
        record_partial.write_text(f"{partial.stat().st_size} {_digest(partial)}\n",
                                  encoding="ascii")
        record.unlink(missing_ok=True)     # never a record that vouches for the old library
        partial.replace(library)           # atomic: a process never loads half a file
        record_partial.replace(record)
    except (OSError, subprocess.CalledProcessError) as error:
        warnings.warn(f"jit: compiling {name} failed ({error}); it stays interpreted",
                      RuntimeWarning, stacklevel=3)
        return False
    finally:
        partial.unlink(missing_ok=True)
        record_partial.unlink(missing_ok=True)
    COMPILE_SECONDS[name] = time.perf_counter() - start
    return True


#: s: after SIGTERM, how long an interrupted compiler may take to clean up before SIGKILL
COMPILER_GRACE_S = 2.0


def run_compiler(command: list[str], work_directory: Path) -> None:
    """Run the C compiler in a process group of its own, its temporary files in `work_directory`
    (TMPDIR), and raise CalledProcessError if it fails.

    gcc runs cc1 and as as its children. If this process is interrupted while it waits (any
    exception: a signal's KeyboardInterrupt), the whole group gets SIGTERM (gcc removes its
    temporary files), then SIGKILL once gcc has exited or after COMPILER_GRACE_S, and the
    interrupt goes on: nothing of the compile outlives the run. (subprocess.run kills gcc alone,
    and cc1 went on compiling as an orphan.) In its own group the compiler does not get a
    terminal's Ctrl-C itself: this process ends it.
    """
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               process_group=0,
                               env={**os.environ, "TMPDIR": str(work_directory)})
    try:
        out, err = process.communicate()
    except BaseException:
        _end_process_group(process)
        raise
    if process.returncode:
        raise subprocess.CalledProcessError(process.returncode, command, out, err)


def _end_process_group(process: subprocess.Popen) -> None:
    """SIGTERM to the compiler's group; SIGKILL to what is left of it once gcc has exited (not
    yet reaped, so that its pid, the group's id, cannot be reused) or after the grace time;
    then gcc is reaped."""
    group = process.pid  # process_group=0: gcc leads its own group
    with contextlib.suppress(ProcessLookupError):
        os.killpg(group, signal.SIGTERM)
    deadline = time.monotonic() + COMPILER_GRACE_S
    while time.monotonic() < deadline and not _exited(process):
        time.sleep(0.01)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(group, signal.SIGKILL)
    process.wait()


def _exited(process: subprocess.Popen) -> bool:
    """The child has exited (it is not reaped: waitid with WNOWAIT)."""
    try:
        return os.waitid(os.P_PID, process.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None
    except ChildProcessError:  # reaped already
        return True


@contextlib.contextmanager
def _entry_lock(library: Path):
    """One process at a time checks and fills a cache entry (the others wait, then load it)."""
    with open(library.with_name(library.name + ".lock"), "a+") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
