"""docs/cli.md stays complete: every command, argument, option and exit code is documented.

The click command tree of ``hybrid.cli.main.main`` is walked (nothing is run or solved) and
compared with the reference page:

- every command has a section headed ``hybrid <command> [<subcommand>]`` holding its usage
  line (``hybrid solve [OPTIONS] CASE``), and a leaf command's section (or its group's) says
  its exit codes;
- every option's long flag (``--out``, both halves of ``--elastic/--strict``) is mentioned in
  its command's section and has a table row there or in its group's section; the row lists
  every choice of a choice option and the default of an option that shows one in ``--help``;
  every argument has a row; ``-h/--help`` and ``--version`` have rows in "Global options";
- conversely, a flag with a row in a command's section is a real option of that command (or of
  one of its subcommands), so an option removed from the code cannot linger in the page;
- the exit-code table lists every ``EXIT_*`` constant of :mod:`hybrid.cli.errors` with its
  code, and no constant that does not exist;
- the alias table lists exactly :data:`hybrid.cases.overrides.ALIASES`.

The checks are functions of the page's text, so the last tests feed them a damaged copy and
assert that the damage is found.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import click
import pytest

from hybrid.cases.overrides import ALIASES
from hybrid.cli import errors
from hybrid.cli.main import main

DOC_PATH = Path(__file__).resolve().parent.parent / "docs" / "cli.md"
ROOT = "hybrid"
GLOBAL_SECTION = "Global options"
EXIT_SECTION = "Exit codes"
SCRIPT_SECTION = "Using the exit code in a script"
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*$")
_FLAG = re.compile(r"(?<![\w-])(--?[A-Za-z][A-Za-z0-9-]*)")
_CELL_SPLIT = re.compile(r"(?<!\\)\|")


@dataclass(frozen=True)
class Entry:
    """One command of the tree: its full name (``"hybrid bench nlp"``), its ancestors' names
    (root first), the click command and a context like the one ``hybrid`` would give it."""

    name: str
    ancestors: tuple[str, ...]
    command: click.Command
    context: click.Context


def command_tree(group: click.Group = main) -> list[Entry]:
    """Every command below and including ``group``, parents before children."""
    root_context = click.Context(group, info_name=ROOT, **group.context_settings)
    entries: list[Entry] = []

    def walk(command: click.Command, context: click.Context, ancestors: tuple[str, ...]):
        entries.append(Entry(context.command_path, ancestors, command, context))
        if isinstance(command, click.Group):
            for name in sorted(command.list_commands(context)):
                child = command.get_command(context, name)
                walk(child, click.Context(child, info_name=name, parent=context),
                     (*ancestors, context.command_path))

    walk(group, root_context, ())
    return entries


def long_flags(option: click.Option) -> list[str]:
    """``--out``; both ``--elastic`` and ``--strict`` of a flag pair."""
    return [flag for flag in (*option.opts, *option.secondary_opts) if flag.startswith("--")]


def options_of(entry: Entry) -> list[click.Option]:
    """The options of a command, its help option excluded (documented once, globally)."""
    help_option = entry.command.get_help_option(entry.context)
    return [p for p in entry.command.get_params(entry.context)
            if isinstance(p, click.Option) and p is not help_option]


# ---------------------------------------------------------------- reading the page


def sections(text: str) -> dict[str, str]:
    """Heading title (backticks removed) -> the text up to the next heading of the same or a
    higher level (so a section holds its subsections)."""
    lines = text.splitlines()
    headings = []
    in_code = False
    for number, line in enumerate(lines):
        if line.lstrip().startswith("```"):
            in_code = not in_code
            continue
        match = None if in_code else _HEADING.match(line)
        if match:
            headings.append((number, len(match[1]), match[2].replace("`", "").strip()))
    found: dict[str, str] = {}
    for index, (start, level, title) in enumerate(headings):
        end = next((n for n, lvl, _ in headings[index + 1:] if lvl <= level), len(lines))
        found[title] = "\n".join(lines[start + 1:end])
    return found


def table_rows(text: str) -> list[list[str]]:
    """The cells of every table row (header and separator rows excluded)."""
    rows = []
    for line in text.splitlines():
        stripped = line.strip()
        if not stripped.startswith("|"):
            continue
        cells = [cell.strip() for cell in _CELL_SPLIT.split(stripped.strip("|"))]
        if all(set(cell) <= set("-: ") for cell in cells):
            continue
        rows.append(cells)
    return rows


def row_flags(row: list[str]) -> set[str]:
    """The flags named in a row's first cell (``--set``, ``-h``)."""
    return set(_FLAG.findall(row[0])) if row else set()


def rows_for_flag(text: str, flag: str) -> list[list[str]]:
    return [row for row in table_rows(text) if flag in row_flags(row)]


# ---------------------------------------------------------------- the checks


def check_commands(text: str, tree: list[Entry]) -> list[str]:
    """Problems with the commands, arguments and options (empty: the page is complete)."""
    found = sections(text)
    problems: list[str] = []
    for entry in tree:
        if entry.name == ROOT:
            own = found.get(GLOBAL_SECTION)
            if own is None:
                problems.append(f"no section {GLOBAL_SECTION!r}")
                continue
            context_sections = [own]
        else:
            own = found.get(entry.name)
            if own is None:
                problems.append(f"no section headed `{entry.name}`")
                continue
            context_sections = [own] + [found[a] for a in entry.ancestors if a in found]
        searchable = "\n".join(context_sections)
        if entry.name != ROOT:
            pieces = entry.command.collect_usage_pieces(entry.context)
            usage = " ".join([entry.name, *pieces])
            if usage not in own:
                problems.append(f"{entry.name}: usage line {usage!r} missing")
            if not isinstance(entry.command, click.Group) and "Exit codes" not in searchable:
                problems.append(f"{entry.name}: its exit codes are not stated")
        for param in entry.command.get_params(entry.context):
            if isinstance(param, click.Argument):
                name = param.human_readable_name
                if not any(row[0] == f"`{name}`" for row in table_rows(own)):
                    problems.append(f"{entry.name}: argument {name} has no table row")
        for option in options_of(entry):
            for flag in long_flags(option):
                if not re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", own):
                    problems.append(f"{entry.name}: option {flag} not mentioned in its section")
                rows = rows_for_flag(searchable, flag)
                if not rows:
                    problems.append(f"{entry.name}: option {flag} has no table row")
                    continue
                row = " | ".join(rows[0])
                if isinstance(option.type, click.Choice):
                    problems += [f"{entry.name}: {flag}: choice {choice!r} not in its row"
                                 for choice in option.type.choices if str(choice) not in row]
                if option.show_default and not option.is_flag and str(option.default) not in row:
                    problems.append(f"{entry.name}: {flag}: default {option.default!r} not in "
                                    f"its row")
        problems += _stale_rows(entry, own, tree)
    problems += _help_rows(found.get(GLOBAL_SECTION, ""), tree[0])
    return problems


def _stale_rows(entry: Entry, own: str, tree: list[Entry]) -> list[str]:
    """Flags with a row in ``entry``'s section that neither it nor a subcommand has."""
    below = [e for e in tree if e is entry or entry.name in e.ancestors]
    known = set()
    for item in below:
        for param in item.command.get_params(item.context):
            if isinstance(param, click.Option):
                known.update((*param.opts, *param.secondary_opts))
    documented = set().union(*(row_flags(row) for row in table_rows(own))) if own else set()
    return [f"{entry.name}: row for {flag}, which the command does not have"
            for flag in sorted(documented - known)]


def _help_rows(global_text: str, root: Entry) -> list[str]:
    help_option = root.command.get_help_option(root.context)
    names = list(help_option.opts) if help_option is not None else []
    return [f"{GLOBAL_SECTION}: no row for {name}" for name in names
            if not rows_for_flag(global_text, name)]


def exit_constants() -> dict[str, int]:
    """``EXIT_*`` integer constants of :mod:`hybrid.cli.errors`."""
    return {name: value for name, value in vars(errors).items()
            if name.startswith("EXIT_") and isinstance(value, int)}


def check_exit_table(text: str, constants: dict[str, int]) -> list[str]:
    """Every constant in the exit-code table with its code, and no unknown constant there."""
    table = sections(text).get(EXIT_SECTION)
    if table is None:
        return [f"no section {EXIT_SECTION!r}"]
    rows = table_rows(table)
    problems = []
    for name, code in constants.items():
        matching = [row for row in rows if f"`{name}`" in row]
        if not matching:
            problems.append(f"exit-code table: no row for {name}")
        elif not any(str(code) in row for row in matching):
            problems.append(f"exit-code table: {name} is not listed with code {code}")
    for row in rows:
        for name in re.findall(r"`(EXIT_\w+)`", " ".join(row)):
            if name not in constants:
                problems.append(f"exit-code table: {name} is not a constant of hybrid.cli.errors")
    return problems


def check_aliases(text: str, aliases: dict[str, str]) -> list[str]:
    """The alias table (header ``alias | path``) lists exactly ``aliases``."""
    rows = table_rows(text)
    documented = {}
    for row in rows:
        if len(row) == 2 and row[0].startswith("`") and row[1].startswith("`"):
            documented[row[0].strip("`")] = row[1].strip("`")
    problems = [f"alias {key!r} -> {path!r} missing" for key, path in aliases.items()
                if documented.get(key) != path]
    problems += [f"alias {key!r} documented but not in ALIASES" for key in documented
                 if key not in aliases]
    return problems


# ---------------------------------------------------------------- the tests


@pytest.fixture(scope="module")
def doc() -> str:
    return DOC_PATH.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def tree() -> list[Entry]:
    return command_tree()


def test_the_tree_is_walked(tree):
    """The walk reaches every registered command and every leaf has options to check."""
    names = {entry.name for entry in tree}
    assert {f"{ROOT} {name}" for name in main.commands} <= names
    bench = main.commands["bench"]
    assert {f"{ROOT} bench {name}" for name in bench.commands} <= names
    leaves = [e for e in tree if not isinstance(e.command, click.Group)]
    assert leaves and all(options_of(e) for e in leaves)


def test_every_command_and_option_is_documented(doc, tree):
    assert check_commands(doc, tree) == []


def test_exit_code_table_matches_errors_module(doc):
    constants = exit_constants()
    assert set(constants.values()) >= {0, 2, 3, 4}
    assert check_exit_table(doc, constants) == []


def test_alias_table_matches_overrides(doc):
    assert check_aliases(doc, dict(ALIASES)) == []


def test_script_section_has_a_bash_example(doc):
    script = sections(doc).get(SCRIPT_SECTION, "")
    assert "```bash" in script
    assert "$?" in script


# ---- the checks find damage (so that the tests above can fail)


def _without_line(text: str, needle: str) -> str:
    lines = text.splitlines()
    kept = [line for line in lines if needle not in line]
    assert len(kept) == len(lines) - 1, f"{needle!r} should be on exactly one line"
    return "\n".join(kept)


def _replace_line(text: str, start: str, new: str) -> str:
    lines = text.splitlines()
    hits = [index for index, line in enumerate(lines) if line.startswith(start)]
    assert len(hits) == 1, f"{start!r} should start exactly one line"
    lines[hits[0]] = new
    return "\n".join(lines)


def test_a_missing_option_row_is_found(doc, tree):
    damaged = _without_line(doc, "| `--workers INTEGER` |")
    assert any("--workers has no table row" in p for p in check_commands(damaged, tree))


def test_a_missing_section_is_found(doc, tree):
    damaged = doc.replace("## `hybrid feeders`", "## Feeders")
    assert "no section headed `hybrid feeders`" in check_commands(damaged, tree)


def test_a_missing_choice_or_default_is_found(doc, tree):
    solve_format = "| `--format [json\\|parquet]` | choice, repeatable | `json` | format(s) of the"
    damaged = _replace_line(doc, solve_format,
                            "| `--format FORMAT` | choice, repeatable | `json` | the signal |")
    damaged = damaged.replace("| `--steps INTEGER` | integer >= 1 | `50` |",
                              "| `--steps INTEGER` | integer >= 1 | fifty |")
    problems = check_commands(damaged, tree)
    assert "hybrid solve: --format: choice 'parquet' not in its row" in problems
    assert "hybrid paper: --steps: default 50 not in its row" in problems


def test_a_stale_option_row_is_found(doc, tree):
    damaged = doc.replace("| `--per-bus` | flag |", "| `--per-branch` | flag |")
    problems = check_commands(damaged, tree)
    assert "hybrid check: row for --per-branch, which the command does not have" in problems
    assert "hybrid check: option --per-bus has no table row" in problems


def test_a_wrong_exit_code_is_found(doc):
    constants = exit_constants()
    damaged = doc.replace("| `EXIT_INFEASIBLE` | 3 |", "| `EXIT_INFEASIBLE` | 5 |")
    assert check_exit_table(damaged, constants) == [
        "exit-code table: EXIT_INFEASIBLE is not listed with code 3"]
    extra = {**constants, "EXIT_UNHEARD_OF": 99}
    assert check_exit_table(doc, extra) == ["exit-code table: no row for EXIT_UNHEARD_OF"]


def test_a_missing_alias_is_found(doc):
    assert check_aliases(doc, {**ALIASES, "ambient_degc": "ensembles[*].chain.tcl.ambient_degc"}) \
        == ["alias 'ambient_degc' -> 'ensembles[*].chain.tcl.ambient_degc' missing"]
