"""Compile CasADi Functions to C once and cache the shared libraries on disk.

The cache key is a hash of the generated C source (and of the compiler flags), so a changed OCP
compiles anew and an unchanged one loads at once, also in a new process (CI pays the compile time
once per cache). The cache directory is ``$BIPED_NMPC_CACHE`` or ``$XDG_CACHE_HOME/biped-cosim/nmpc``
(default ``~/.cache/biped-cosim/nmpc``).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from pathlib import Path

import casadi as ca

COMPILER = os.environ.get("CC", "gcc")
FLAGS = ("-O1", "-fPIC", "-shared")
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
    with tempfile.TemporaryDirectory() as work:
        source_name = f"{name}.c"
        generator = ca.CodeGenerator(source_name, {"with_header": False})
        generator.add(function)
        generator.generate(work + os.sep)
        source = Path(work, source_name).read_text()
        key = hashlib.sha256((source + " ".join(FLAGS) + ca.__version__).encode()).hexdigest()[:20]
        directory = cache_directory()
        directory.mkdir(parents=True, exist_ok=True)
        library = directory / f"{name}_{key}.so"
        if not library.exists():
            start = time.perf_counter()
            partial = directory / f".{name}_{key}.{os.getpid()}.so"
            try:
                subprocess.run([COMPILER, *FLAGS, "-o", str(partial), str(Path(work, source_name)),
                                "-lm"], check=True, capture_output=True)
            except (OSError, subprocess.CalledProcessError) as error:
                warnings.warn(f"jit: compiling {name} failed ({error}); it stays interpreted",
                              RuntimeWarning, stacklevel=2)
                return function
            partial.replace(library)  # atomic: concurrent processes never load half a file
            COMPILE_SECONDS[name] = time.perf_counter() - start
    return ca.external(name, str(library))
