"""A whole NMPC cache entry that does not load on this machine (issue 31, item 12): a cache
shared with a machine of another CPU type holds libraries whose records match but which the
loader refuses. The entry is rebuilt once, with one warning, and the next run loads it."""

from __future__ import annotations

import hashlib
import stat
from pathlib import Path

from test_nmpc_cache import entry, pytestmark, run_probe  # noqa: F401 - the compiler skip

NOT_LOADABLE = b"\x7fELF" + b"\x02\x01\x01" + bytes(9) + b"an aarch64 build, say" * 100


def replace_keeping_the_record_true(library: Path, content: bytes) -> None:
    """Put `content` in the entry and a record that vouches for it (as the other machine's
    compile wrote it)."""
    library.write_bytes(content)
    record = Path(f"{library}.sha256")
    record.write_text(f"{len(content)} {hashlib.sha256(content).hexdigest()}\n", encoding="ascii")


def warnings_of(stdout: str) -> list[str]:
    return [line for line in stdout.splitlines() if line.startswith("warning")]


def test_a_whole_entry_that_does_not_load_is_rebuilt_once_with_one_warning(tmp_path):
    assert run_probe(tmp_path).returncode == 0
    library = entry(tmp_path)
    whole = library.read_bytes()
    replace_keeping_the_record_true(library, NOT_LOADABLE)
    second = run_probe(tmp_path)
    # before: RuntimeError "Cannot load shared library" in every run, the entry never rebuilt
    assert second.returncode == 0, second.stderr
    assert "value 10.0" in second.stdout
    (warning,) = warnings_of(second.stdout)
    assert f"the cached library {library} does not load on this machine" in warning
    assert "rebuilding it" in warning
    assert library.read_bytes() == whole
    third = run_probe(tmp_path)
    assert third.returncode == 0 and warnings_of(third.stdout) == []


def test_a_rebuilt_entry_that_does_not_load_either_leaves_the_function_interpreted(tmp_path,
                                                                                monkeypatch):
    """A compiler whose output never loads: two warnings (the rebuild, then interpreted), no
    loop, and the function still evaluates."""
    compiler = tmp_path / "bad_cc"
    compiler.write_text('#!/bin/sh\nwhile [ "$1" != "-o" ]; do shift; done\n'
                        'printf "not a library" > "$2"\n')
    compiler.chmod(compiler.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("CC", str(compiler))  # read by the probe's codegen at its import
    probe = run_probe(tmp_path / "cache")
    assert probe.returncode == 0, probe.stderr
    assert "value 10.0" in probe.stdout
    first, second = warnings_of(probe.stdout)
    assert "does not load on this machine" in first and "rebuilding it" in first
    assert "does not load either" in second and "stays interpreted" in second
