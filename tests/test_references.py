"""No reference in the repository (code, docs, README, configs) points to a file that is not there.

A reference is a path with at least one folder ending in a source or data suffix
(`core/rbf.py`, `docs/nmpc.md`, `configs/examples/reference_walker.toml`). It holds when that
path exists from the repository's root, from the referring file's folder or from configs/ (config
paths of the campaign's scenarios). Not references: placeholders (a part in capitals: DIR/,
NAME.py, docs/X.md), what a run or an FMU holds (runs/..., resources/..., documentation/...,
binaries/...), and a path a file reads from an old commit with `git show REV:PATH`.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCANNED = (".py", ".md", ".toml", ".c", ".sh", ".cfg", ".txt")
REFERENCE = re.compile(r"(?<![\w/.:~$-])((?:[A-Za-z0-9_.-]+/)+[A-Za-z0-9_-]+"
                       r"\.(?:py|md|toml|json|csv|npz|c|sh|txt))\b")
#: what a run directory, an FMU or an SSP archive holds, not a file of the repository
NOT_IN_THE_REPOSITORY = ("runs/", "resources/", "documentation/", "binaries/", "/tmp/")
GIT_SHOW = re.compile(r"git show ([0-9a-f]{7,40}):(\S+?)`")


def repository_files() -> list[str]:
    listed = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                            cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return sorted({name for name in listed.splitlines()
                   if name.endswith(SCANNED) and (ROOT / name).is_file()})


def _placeholder(reference: str) -> bool:
    return any(re.fullmatch(r"[A-Z][A-Z_]*", part.split(".")[0])
               for part in reference.split("/"))


def _at_commit(revision: str, path: str) -> bool:
    return subprocess.run(["git", "cat-file", "-e", f"{revision}:{path}"], cwd=ROOT,
                          capture_output=True).returncode == 0


def dangling_references(name: str, text: str) -> set[str]:
    """The references in `text` (of the file `name`) that point to no file."""
    folder = (ROOT / name).parent
    old = {path for revision, path in GIT_SHOW.findall(text) if _at_commit(revision, path)}
    missing = set()
    for reference in set(REFERENCE.findall(text)):
        if (_placeholder(reference) or reference.startswith(NOT_IN_THE_REPOSITORY)
                or reference in old):
            continue
        if any((base / reference).exists() for base in (ROOT, folder, ROOT / "configs")):
            continue
        missing.add(reference)
    return missing


def test_no_reference_points_to_a_file_that_does_not_exist():
    found = {}
    for name in repository_files():
        missing = dangling_references(name, (ROOT / name).read_text(encoding="utf-8",
                                                                    errors="replace"))
        if missing:
            found[name] = sorted(missing)
    assert not found, found


def test_the_check_finds_a_dangling_reference_and_accepts_the_others():
    gone = "/".join(("components", "rbf.py"))  # joined, so that this file cites no missing file
    text = (f"see {gone} and core/rbf.py, runs/demo/results.csv, DIR/summary.json, "
            "`git show 8e946f2:benchmarks/nmpc_scenarios.py`, benchmarks/nmpc_scenarios.py")
    assert dangling_references("docs/campaign.md", text) == {gone}
