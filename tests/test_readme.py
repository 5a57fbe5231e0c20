"""The README's promises that can drift: its first two commands, its length and its command
list, the topic table of docs/nodes.md, and no issue numbers anywhere in the product."""

from __future__ import annotations

import re

from conftest import REPO

from twipr_msgs_py.topics import TOPICS

README = (REPO / "README.md").read_text()
NODES_DOC = (REPO / "docs" / "nodes.md").read_text()


def test_topic_table_matches_the_interface_package() -> None:
    rows = {}
    for line in NODES_DOC.splitlines():
        m = re.match(r"\| (`/[^|]+`) \| ([a-z_]+/[A-Za-z]+)", line)
        if m:
            for name in re.findall(r"`(/[^`]+)`", m.group(1)):
                rows[name] = m.group(2)
    for spec in TOPICS:
        pkg, _, cls = spec.type.split("/")
        assert rows.get(spec.name) == f"{pkg}/{cls}", f"{spec.name} missing or wrong in nodes.md"
    assert set(rows) == {s.name for s in TOPICS}


def test_readme_starts_with_the_two_commands_and_ci_runs_the_second() -> None:
    block = README.split("```")[1]
    commands = [ln.split("#")[0].strip() for ln in block.splitlines()[1:] if ln.strip()]
    assert commands == ["./run demo", "./run test"]
    ci = (REPO / ".ci" / "run").read_text()
    assert re.search(r"^\./run test\s*$", ci, re.M)


def test_readme_is_short_and_names_every_command() -> None:
    assert len(README.splitlines()) <= 220
    pyproject = (REPO / "pyproject.toml").read_text()
    scripts = re.search(r"^\[project\.scripts\]\n(.*?)^\[", pyproject, re.M | re.S)
    names = re.findall(r"^(twipr-[a-z-]+) =", scripts.group(1), re.M)
    assert len(names) > 10
    missing = [n for n in names if not re.search(rf"`{n}[` ]", README)]
    assert not missing, f"not in the README's commands: {missing}"


def test_no_issue_numbers_in_the_product() -> None:
    pattern = re.compile(r"issue ?#?[0-9]+", re.I)
    hits = []
    for path in [REPO / "README.md", REPO / "run", REPO / "pyproject.toml",
                 *[p for d in ("docs", "twipr_msgs_py", "twipr_sim", "twipr_estimation",
                               "twipr_control", "twipr_bringup", "tests", "bench", "examples")
                   for p in (REPO / d).rglob("*") if p.is_file()
                   and p.suffix in {".py", ".md", ".yaml", ".json", ".xml", ".html"}]]:
        for i, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if pattern.search(line) and path.name != "test_readme.py":
                hits.append(f"{path.relative_to(REPO)}:{i}")
    assert not hits, hits
