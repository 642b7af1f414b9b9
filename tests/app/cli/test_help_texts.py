"""Every command's ``--help`` speaks to a user: methods are named with their papers, not the
project's internal names for them, and each help ends with examples to copy."""

from __future__ import annotations

import re

import pytest

from rigcal.app.cli import main
from rigcal.app.cli.commands import COMMANDS
from rigcal.app.methods.registry import METHODS

#: a "§" must follow one of these within the same sentence
PAPERS = ("Tsai", "Jain", "Ramalingam", "Horaud")


def _help(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    with pytest.raises(SystemExit) as e:
        main([*argv, "--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


def _internal_language(text: str) -> list[str]:
    """The phrases of ``text`` a user cannot follow: seed numbers, DESIGN.md, a § with no paper."""
    flat = " ".join(text.split())
    bad = re.findall(r"seed \d+[^;,)]*", flat) + re.findall(r"DESIGN\S*", flat)
    for m in re.finditer("§", flat):
        before = flat[max(0, m.start() - 80):m.start()]
        if not any(p in before for p in PAPERS):
            bad.append(flat[max(0, m.start() - 40):m.end() + 10])
    return bad


@pytest.mark.parametrize("command", list(COMMANDS))
def test_a_commands_help_names_papers_not_seeds(capsys: pytest.CaptureFixture[str], command: str) -> None:
    assert _internal_language(_help(capsys, command)) == []


@pytest.mark.parametrize("command", list(COMMANDS))
def test_a_commands_help_ends_with_examples(capsys: pytest.CaptureFixture[str], command: str) -> None:
    text = _help(capsys, command)
    tail = text.rstrip().split("examples:")[-1]
    lines = [ln.strip() for ln in tail.strip().splitlines()]
    assert "examples:" in text
    assert 2 <= len(lines) <= 3 or command == "devices" and len(lines) == 2
    assert all(ln.startswith(f"rigcal {command}") for ln in lines), lines


def test_the_example_lines_keep_their_line_breaks(capsys: pytest.CaptureFixture[str]) -> None:
    text = _help(capsys, "calibrate")
    assert "\n  rigcal calibrate demo-session\n" in text


@pytest.mark.parametrize("name", list(METHODS))
def test_a_methods_help_names_its_paper(name: str) -> None:
    assert _internal_language(METHODS[name].help) == []


def test_the_textbook_methods_cite_author_and_section() -> None:
    assert "Tsai 1987" in METHODS["tsai"].help and "§10.2" in METHODS["tsai"].help
    assert "Ramalingam, Sturm & Lodha" in METHODS["generic-auto"].help
    assert "Horaud" in METHODS["selfcal"].help


def test_the_demo_list_names_papers_not_seeds(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--list"]) == 0
    assert _internal_language(capsys.readouterr().out) == []
