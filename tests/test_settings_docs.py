"""docs/nmpc.md's "Settings" section names every NmpcSettings field, and states their number."""

import dataclasses
import re
from pathlib import Path

from biped_cosim.components.controller.settings import NmpcSettings

DOC = Path(__file__).resolve().parents[1] / "docs" / "nmpc.md"


def settings_section() -> str:
    text = DOC.read_text()
    start = text.index("## Settings (")
    return text[start:text.index("\n## ", start + 1)]


def test_every_setting_is_documented_with_its_kind():
    section = settings_section()
    names = [field.name for field in dataclasses.fields(NmpcSettings)]
    assert f"## Settings ({len(names)})" in section
    missing = [name for name in names if f"`{name}`" not in section]
    assert not missing, f"docs/nmpc.md, Settings, does not name {missing}"
    counts = [int(n) for n in re.findall(r"\*\*[^*]+\((\d+)\)[:,]\*\*", section)]
    assert len(counts) == 4 and sum(counts) == len(names), counts
