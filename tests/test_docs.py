"""The README and docs/ stay true: the quickstart's commands parse, every relative link resolves, the
MCP server page is what its generator writes, and commands have one spelling."""

from __future__ import annotations

import re
import shlex
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from arbo_mcp.cli import main as arbo
from tests.conftest import ROOT

PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def quickstart_commands() -> list[list[str]]:
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Quickstart", 1)[1].split("\n## ", 1)[0]
    commands = []
    for block in re.findall(r"```sh\n(.*?)```", section, flags=re.S):
        for line in block.splitlines():
            words = shlex.split(line, comments=True)
            if words[:1] == ["arbo"]:
                commands.append(words[1:])
    return commands


def test_the_quickstart_has_the_four_steps_commands():
    used = {words[0] for words in quickstart_commands()}
    assert {"tasks", "run", "view", "summary", "validate"} <= used


@pytest.mark.parametrize("words", quickstart_commands(), ids=lambda words: " ".join(words)[:60])
def test_every_quickstart_command_parses_with_its_options(words):
    # --help is eager: click parses every option first (an unknown one or a missing value fails), then
    # prints the help instead of running the command.
    result = CliRunner().invoke(arbo, [*words, "--help"])
    assert result.exit_code == 0, result.output
    assert "Usage:" in result.output


def _anchors(page: Path) -> set[str]:
    anchors = set()
    for heading in re.findall(r"^#{1,6} (.+)$", page.read_text(), flags=re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.replace("`", "").strip().lower()).replace(" ", "-")
        anchors.add(slug)
    return anchors


def relative_links() -> list[tuple[Path, str]]:
    found = []
    for page in PAGES:
        text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
        for target in LINK.findall(text):
            if not re.match(r"[a-z]+:", target):
                found.append((page, target))
    return found


def test_the_pages_have_relative_links_to_check():
    assert len(relative_links()) > 50


@pytest.mark.parametrize(("page", "target"), relative_links(), ids=lambda v: str(v)[-50:])
def test_every_relative_link_resolves_to_a_file_and_heading(page, target):
    path, _, anchor = target.partition("#")
    resolved = (page.parent / path).resolve() if path else page
    assert resolved.exists(), f"{page.relative_to(ROOT)} links to {target}, which does not exist"
    if anchor:
        assert anchor in _anchors(resolved), f"{page.relative_to(ROOT)} links to {target}: no such heading"


def test_the_mcp_server_page_is_what_the_script_generates_from_the_servers_schemas():
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import mcp_server_doc
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    committed = (ROOT / "docs" / "mcp-server.md").read_text()
    assert committed == mcp_server_doc.render(), "run python scripts/mcp_server_doc.py"
    assert "### write_candidate" in committed


def test_commands_have_one_spelling_in_the_readme_and_docs():
    spelled = [
        f"{page.relative_to(ROOT)}: {m}"
        for page in PAGES
        for m in re.findall(r"\.venv/bin/(?:arbo|python)\b", page.read_text())
    ]
    assert spelled == []


def test_no_placeholder_is_left_in_the_pages():
    markers = ("QUICKSTART_TIME", "SUITE_TABLE", "TODO", "TBD")
    assert [(page.name, m) for page in PAGES for m in markers if m in page.read_text()] == []
