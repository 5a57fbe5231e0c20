"""The README's promises that can drift: its topic table and its first two commands."""

from __future__ import annotations

import re

from conftest import REPO

from twipr_msgs_py.topics import TOPICS

README = (REPO / "README.md").read_text()


def test_readme_topic_table_matches_the_interface_package() -> None:
    rows = {}
    for line in README.splitlines():
        m = re.match(r"\| (`/[^|]+`) \| ([a-z_]+/[A-Za-z]+)", line)
        if m:
            for name in re.findall(r"`(/[^`]+)`", m.group(1)):
                rows[name] = m.group(2)
    for spec in TOPICS:
        pkg, _, cls = spec.type.split("/")
        assert rows.get(spec.name) == f"{pkg}/{cls}", f"{spec.name} missing or wrong in README"
    assert set(rows) == {s.name for s in TOPICS}


def test_readme_starts_with_the_two_commands_and_ci_runs_the_second() -> None:
    block = README.split("```")[1]
    commands = [ln.split("#")[0].strip() for ln in block.splitlines()[1:] if ln.strip()]
    assert commands == ["./run demo", "./run test"]
    ci = (REPO / ".ci" / "run").read_text()
    assert re.search(r"^\./run test\s*$", ci, re.M)
