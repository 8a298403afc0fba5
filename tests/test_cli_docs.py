"""docs/cli.md and the parser agree: every option of every command has a help line that
names its default (where it has one), appears in the command's option table in docs/cli.md,
and every option those tables list exists. Reads the parser only: nothing runs."""
import argparse
import pathlib
import re

import pytest

from granjax.cli import COMMANDS, build_parser

CLI_MD = pathlib.Path(__file__).resolve().parents[1] / "docs" / "cli.md"
HEADING = re.compile(r"^#+ `granjax (\w[\w-]*)`")
OPTION = re.compile(r"`(--[a-z][a-z0-9-]*)")


def _subparsers():
    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return sub.choices


def _actions(command):
    return [a for a in _subparsers()[command]._actions if not isinstance(a, argparse._HelpAction)]


def documented_options(text=None) -> dict:
    """{command: options in the first column of the option tables of its section} of cli.md;
    a section starts at a heading naming `granjax COMMAND` and ends at the next heading."""
    text = CLI_MD.read_text() if text is None else text
    found, command, in_table = {}, None, False
    for line in text.splitlines():
        if line.startswith("#"):
            m = HEADING.match(line)
            command, in_table = (m.group(1) if m else None), False
            continue
        if not line.startswith("|"):
            in_table = False
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[0] == "option":
            in_table = True
        elif in_table and command is not None:
            found.setdefault(command, set()).update(OPTION.findall(cells[0]))
    return found


def _default_text(value):
    if isinstance(value, float):
        return f"{value:g}"
    return value if isinstance(value, str) else str(value)


def test_the_parser_has_every_command():
    assert set(_subparsers()) == set(COMMANDS)


@pytest.mark.parametrize("command", COMMANDS)
def test_every_option_has_a_help_line_naming_its_default(command):
    for action in _actions(command):
        name = action.option_strings[0] if action.option_strings else action.dest
        assert action.help and action.help.strip(), f"granjax {command} {name}: no help line"
        has_default = not (action.default is None or action.default is False or action.default == argparse.SUPPRESS)
        if has_default:
            assert "default" in action.help.lower(), f"granjax {command} {name}: the help names no default"
            if isinstance(action.default, (int, float, str)) and "%(default)" not in action.help:
                assert _default_text(action.default) in action.help, \
                    f"granjax {command} {name}: the help does not say the default {action.default!r}"


@pytest.mark.parametrize("command", COMMANDS)
def test_every_option_is_in_cli_md_and_every_option_there_exists(command):
    in_parser = {s for a in _actions(command) for s in a.option_strings if s.startswith("--")}
    in_docs = documented_options().get(command, set())
    assert in_parser - in_docs == set(), f"granjax {command}: options missing from docs/cli.md"
    assert in_docs - in_parser == set(), f"granjax {command}: docs/cli.md lists options the parser lacks"


def test_the_docs_reader_sees_a_missing_and_an_extra_option():
    text = "## `granjax run`\n\n| option | default |\n|---|---|\n| `--seed S` | 0 |\n| `--gone` | |\n"
    assert documented_options(text) == {"run": {"--seed", "--gone"}}
    assert documented_options("## other\n| option |\n|---|\n| `--seed` |\n") == {}


def test_the_help_texts_point_to_the_docs_not_to_readme_sections():
    for command in COMMANDS:
        for action in _actions(command):
            assert "README" not in (action.help or ""), f"granjax {command} {action.option_strings}: {action.help}"
