"""Imports flow with the data, never back: a package imports only the packages before it."""

import re
from pathlib import Path

import modeswitch

RANK = {
    "testbed": 0,
    "data": 1,
    "intent": 2,
    "trajectory": 3,
    "comms": 4,
    "completion": 4,
    "switching": 5,
    "runtime": 6,
    "experiments": 7,
    "cli": 8,
}
IMPORT = re.compile(r"^\s*(?:from|import) modeswitch\.(\w+)", re.MULTILINE)


def test_no_package_imports_a_later_one():
    root = Path(modeswitch.__file__).parent
    backwards = []
    for path in root.rglob("*.py"):
        package = path.relative_to(root).parts[0]
        if package not in RANK:
            continue
        for target in IMPORT.findall(path.read_text()):
            if target in RANK and target != package and RANK[target] >= RANK[package]:
                backwards.append(f"{path.relative_to(root)} imports modeswitch.{target}")
    assert backwards == []
