"""The README and docs/ stay true: every `arbo` command in a shell block parses against the real CLI (its
subcommand and flags exist, its values are of the option's type and among its choices), every relative
link resolves, the MCP server page is what its generator writes, and commands have one spelling."""

from __future__ import annotations

import re
import shlex
import sys
from pathlib import Path

import click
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


SHELL_BLOCK = re.compile(r"```(?:sh|bash|shell|console)\n(.*?)```", flags=re.S)
ENV_PREFIX = re.compile(r"^(?:[A-Z_][A-Z0-9_]*=\S+\s+)+")


def shell_commands() -> list[tuple[str, list[str]]]:
    """Every `arbo`/`arbo-mcp` command line of the shell blocks of README and docs/, as (page, words).
    A line that elides its options with `...` shows a fragment, not a command, and is left out."""
    found = []
    for page in PAGES:
        for block in SHELL_BLOCK.findall(page.read_text()):
            for line in block.replace("\\\n", " ").splitlines():
                line = ENV_PREFIX.sub("", line.strip().removeprefix("$ "))
                if " -- " in line and line.startswith("nsenter"):
                    line = line.split(" -- ", 1)[1].strip()  # a command run in another namespace
                if not re.match(r"arbo(-mcp)?\s", line) or "..." in line:
                    continue
                words = shlex.split(line, comments=True)
                found.append((str(page.relative_to(ROOT)), [w for w in words if w != "&"]))
    return found


def _leaf(words: list[str]) -> tuple[click.Command, list[str], str]:
    command, rest, path = arbo, words, "arbo"
    while isinstance(command, click.Group):
        assert rest, f"`{path}` needs a subcommand"
        sub = command.get_command(click.Context(command), rest[0])
        assert sub is not None, f"`{path}` has no subcommand {rest[0]!r}"
        command, rest, path = sub, rest[1:], f"{path} {rest[0]}"
    return command, rest, path


def _check_value(param: click.Parameter, value: str, path: str) -> None:
    kind = param.type
    if isinstance(kind, click.Path | click.File | click.types.StringParamType):
        return  # placeholders such as runs/<run-id> stand for a path the reader has
    if "<" in value or value.isupper():
        return  # a placeholder (<name>, HEAD_IP:6379, MODEL) for the reader's own value
    try:
        kind.convert(value, param, click.Context(arbo))
    except click.BadParameter as exc:
        raise AssertionError(
            f"`{path}`: {value!r} is not a valid {param.name}: {exc.format_message()}"
        ) from None


def check_arbo_command(words: list[str]) -> None:
    """Parse `words` (after `arbo`) as the CLI would, without running the command."""
    command, args, path = _leaf(words)
    ctx = click.Context(command, info_name=path)
    parser = command.make_parser(ctx)
    try:
        values, extra, _ = parser.parse_args(args=list(args))
    except click.UsageError as exc:
        raise AssertionError(f"`{path} {shlex.join(args)}`: {exc.format_message()}") from None
    arguments = [p for p in command.params if isinstance(p, click.Argument)]
    assert len(extra) <= sum(a.nargs if a.nargs > 0 else len(extra) for a in arguments), (
        f"`{path}` takes no argument {extra}"
    )
    for param in command.params:
        given = values.get(param.name)
        if given is None or isinstance(param, click.Argument) or getattr(param, "is_flag", False):
            continue
        for value in given if isinstance(given, list | tuple) else [given]:
            _check_value(param, str(value), path)


def test_the_pages_show_arbo_commands_to_check():
    assert len(shell_commands()) > 40  # the extraction still finds the pages' commands


@pytest.mark.parametrize(
    ("page", "words"), shell_commands(), ids=lambda v: v if isinstance(v, str) else " ".join(v)[:60]
)
def test_every_arbo_command_in_the_docs_parses_against_the_real_cli(page, words):
    if words[0] == "arbo-mcp":
        from arbo_mcp.server.cli import make_parser

        parser = make_parser()
        parser.error = lambda message: pytest.fail(f"{page}: `{shlex.join(words)}`: {message}")
        parser.parse_args(words[1:])
        return
    check_arbo_command(words[1:])


@pytest.mark.parametrize(
    ("words", "wrong"),
    [
        (["run", "--task", "reacher", "--bogus", "1"], "No such option"),
        (["run", "--history", "no-beliefs"], "no-beliefs"),
        (["run", "--budget", "many"], "many"),
        (["runn", "--task", "reacher"], "no subcommand"),
        (["experiment", "stat", "x"], "no subcommand"),
        (["view", "runs/x", "--web"], "requires an argument"),
    ],
)
def test_the_command_check_catches_an_unknown_flag_a_bad_choice_and_a_missing_value(words, wrong):
    with pytest.raises(AssertionError, match=wrong):
        check_arbo_command(words)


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


# docs/architecture.md names modules and packages: each must exist, so the page cannot drift from the tree.

ARCHITECTURE = ROOT / "docs" / "architecture.md"
SOURCE_ROOTS = ("arbo_mcp", "oracle", "tasks", "clients", "tests", "benchmarks", "scripts", "docs")
CODE_SPAN = re.compile(r"`([^`\s]+)`")
DOTTED = re.compile(rf"^(?:{'|'.join(SOURCE_ROOTS[:4])})(?:\.\w+)+$")


def _is_path(span: str) -> bool:
    """A path of the repository: under one of its source folders, or a `*.py` file (a run-directory
    path such as `RUN/host/journal.jsonl` is neither)."""
    if not re.fullmatch(r"[\w.\-/]+", span):
        return False
    return (span.split("/")[0] in SOURCE_ROOTS and "/" in span) or span.endswith(".py")


def named_paths(text: str) -> list[tuple[str, tuple[str, ...]]]:
    """Each path the page names, with the folders named in the same paragraph or list item: a bare file
    name (`loop.py` in the host's item) lies in one of those."""
    found = []
    for paragraph in re.split(r"\n\s*\n", text):
        for block in re.split(r"\n(?=- )", paragraph):
            spans = [s for s in CODE_SPAN.findall(block) if _is_path(s)]
            folders = tuple(s for s in spans if s.endswith("/"))
            found += [(s, folders) for s in spans]
    return found


def path_problem(span: str, folders: tuple[str, ...]) -> str | None:
    """None when the repository holds `span` (a bare name: in one of `folders`); else what is wrong."""
    if "/" in span.rstrip("/") or span.rstrip("/") in SOURCE_ROOTS:
        return None if (ROOT / span).exists() else "does not exist"
    if any((ROOT / folder / span).exists() for folder in folders):
        return None
    return f"is in none of the folders its paragraph names ({', '.join(folders) or 'none'})"


def named_modules(text: str) -> list[str]:
    """The code spans that are a dotted name of ours (`oracle.executors`, `oracle.executors.evaluate_batch`)."""
    return [s for s in CODE_SPAN.findall(text) if DOTTED.match(s)]


def _top_level_names(path: Path) -> set[str]:
    import ast

    names: set[str] = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names |= {t.id for t in targets if isinstance(t, ast.Name)}
        elif isinstance(node, ast.ImportFrom | ast.Import):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names}
    return names


def module_problem(name: str) -> str | None:
    """None when `name` is a module or package of ours, or a top-level name of one; else what is wrong."""
    parts = name.split(".")
    for cut in range(len(parts), 0, -1):
        base = ROOT.joinpath(*parts[:cut])
        file = base / "__init__.py" if base.is_dir() else base.with_suffix(".py")
        if not file.is_file():
            continue
        rest = parts[cut:]
        if not rest or (len(rest) == 1 and rest[0] in _top_level_names(file)):
            return None
        return f"{'.'.join(parts[:cut])} has no {'.'.join(rest)}"
    return "no such module"


def test_the_architecture_page_names_many_modules_to_check():
    text = ARCHITECTURE.read_text()
    assert len(named_paths(text)) > 100
    assert len(named_modules(text)) > 20


@pytest.mark.parametrize(
    ("path", "folders"), sorted(set(named_paths(ARCHITECTURE.read_text()))), ids=lambda v: str(v)[:50]
)
def test_every_module_path_on_the_architecture_page_exists(path, folders):
    problem = path_problem(path, folders)
    assert problem is None, f"docs/architecture.md names {path}, which {problem}"


@pytest.mark.parametrize("name", sorted(set(named_modules(ARCHITECTURE.read_text()))))
def test_every_module_named_on_the_architecture_page_exists(name):
    assert module_problem(name) is None, f"docs/architecture.md names {name}: {module_problem(name)}"


def test_the_architecture_check_catches_a_missing_module_path_and_name():
    text = "- `oracle/` holds `cache.py`, `nowhere.py` and `oracle/executors/`; `RUN/host/journal.jsonl`\n- `x.py`"
    assert [path for path, _ in named_paths(text)] == [
        "oracle/",
        "cache.py",
        "nowhere.py",
        "oracle/executors/",
        "x.py",
    ]
    problems = {path: path_problem(path, folders) for path, folders in named_paths(text)}
    assert problems["oracle/"] is None
    assert problems["cache.py"] is None
    assert (
        problems["nowhere.py"] == "is in none of the folders its paragraph names (oracle/, oracle/executors/)"
    )
    assert problems["x.py"] == "is in none of the folders its paragraph names (none)"
    assert path_problem("oracle/nowhere.py", ()) == "does not exist"
    assert module_problem("oracle.executors.evaluate_batch") is None
    assert module_problem("arbo_mcp.shared") is None
    assert module_problem("oracle.evaluate_batch") == "oracle has no evaluate_batch"
    assert module_problem("oracle.nowhere.deeper") == "oracle has no nowhere.deeper"
