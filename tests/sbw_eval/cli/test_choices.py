"""Every name list of the command line comes from its registry: ``choices=``, help texts, docs."""

from __future__ import annotations

import argparse
import re
from collections.abc import Iterator

import gymnasium
import pytest

import envs  # noqa: F401  (registers the sbw/ environments)
from sbw_eval.cli import build_parser
from sbw_eval.cli.app import COMMAND_MODULES
from sbw_eval.cli.common import OPEN_FORMS, REGISTRIES, listing, names
from tests.support import REPO_ROOT

ROOT = REPO_ROOT

LISTED: dict[tuple[str, str], str] = {
    ("passivity", "controller"): "controller",
    ("return-test", "controller"): "controller",
    ("return-test", "actuator"): "actuator",
    ("flip-test", "controller"): "controller",
    ("estimate", "surface"): "surface",
    ("estimate", "step_from"): "surface",
    ("estimate", "controller"): "controller",
    ("compare-feel", "scenario"): "feel-road",
    ("compare-feel", "controllers"): "controller",
    ("compare-feel", "actuator"): "actuator",
    ("drive", "env"): "env",
    ("drive", "driver"): "driver",
    ("drive", "surface"): "surface",
    ("drive", "controller"): "controller",
    ("drive", "actuator"): "actuator",
    ("train", "surface"): "surface",
    ("train", "algo"): "algorithm",
    ("batch", "engine"): "engine",
    ("batch", "surfaces"): "surface",
    ("batch", "controllers"): "controller",
    ("batch", "actuators"): "actuator",
    ("batch", "drivers"): "driver",
    ("reliability", "engine"): "engine",
}
"""Each option whose help lists a registry's names, and that registry."""

CHOICES = {("thesis-cases", "excitation"): "excitation", ("train", "algo"): "algorithm"}
"""Each option with argparse ``choices``, and the registry they are."""

MENTIONS = {("compare-feel", "scenario", "surface")}
"""Helps that name two of a registry's names without listing it (gravel's curb strike)."""


def _helps(
    parser: argparse.ArgumentParser, command: str = ""
) -> Iterator[tuple[str, argparse.Action]]:
    """``(command, action)`` of every option and argument of every (sub)parser."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for choice in action._choices_actions:  # the commands' own one-line helps
                yield command, choice
            for name, sub in action.choices.items():
                yield from _helps(sub, name if not command else command)
        else:
            yield command, action


def _mentioned(kind: str, text: str) -> set[str]:
    tokens = set(re.findall(r"[\w./:-]+", text))
    return {n for n in names(kind) if n in tokens}


def test_every_help_listing_is_its_registry() -> None:
    found = set()
    for command, action in _helps(build_parser()):
        text = action.help or ""
        key = (command, action.dest)
        if key in LISTED:
            found.add(key)
            assert listing(LISTED[key]) in " ".join(text.split()), (key, text)
        for kind in REGISTRIES:  # a hand-written list: two names of a registry in a help
            if len(_mentioned(kind, text)) >= 2 and (*key, kind) not in MENTIONS:
                assert LISTED.get(key) == kind, (key, kind, text)
    assert found == set(LISTED)


def test_every_choices_list_is_its_registry() -> None:
    found = {}
    for command, action in _helps(build_parser()):
        if action.choices is not None and not isinstance(action, argparse._SubParsersAction):
            found[(command, action.dest)] = tuple(action.choices)
    assert found == {key: names(kind) for key, kind in CHOICES.items()}


def test_the_listings_hold_what_each_registry_accepts() -> None:
    from drivers.catalogue import DRIVERS, LEARNED
    from sbw_eval.stack.controllers.builtin import BUILT_INS

    registered = tuple(e for e in gymnasium.envs.registry if e.startswith("sbw/"))
    assert names("env") == registered
    assert names("driver") == (*DRIVERS, LEARNED)
    assert listing("controller") == ", ".join(BUILT_INS) + " or " + OPEN_FORMS["controller"]
    assert all(names(kind) for kind in REGISTRIES)


def test_the_commands_keep_their_order_and_modules() -> None:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert list(sub.choices) == [
        "passivity", "gamma-map", "thesis-cases", "return-test", "flip-test", "fit", "estimate",
        "compare-feel", "drive", "train", "bundle", "run", "batch", "reliability", "report",
        "compare", "bench", "demo",
    ]  # fmt: skip
    for command, parser in sub.choices.items():
        handler = parser.get_default("func")
        if handler is None:  # ``bundle``: its handler is its sub-command's
            continue
        assert handler.__module__ in {m.__name__ for m in COMMAND_MODULES}, command


def _doc_lists(text: str) -> Iterator[tuple[str, ...]]:
    r"""The name lists of a page: ``{a,b}``, ``a\|b``, three or more backticked names in a row."""
    for m in re.finditer(r"\{([\w/.-]+(?:,[\w/.-]+)+)\}", text):
        yield tuple(m.group(1).split(","))
    for m in re.finditer(r"(?<![\w`])([a-z][\w-]*(?:\\\|[a-z][\w-]*)+)(?![\w`])", text):
        yield tuple(m.group(1).split("\\|"))
    for m in re.finditer(r"`[^`\s]+`(?:, `[^`\s]+`){2,}", text):
        yield tuple(re.findall(r"`([^`]+)`", m.group(0)))


@pytest.mark.parametrize("page", ["reference/cli.md"])
def test_the_docs_lists_are_the_registries(page: str) -> None:
    text = (ROOT / "docs" / page).read_text(encoding="utf-8")
    registries = {kind: set(names(kind)) for kind in REGISTRIES}
    lists = list(_doc_lists(text))
    assert lists
    for listed in lists:
        given = set(listed) - {"policy:DIR", "package.module:Name"}
        kinds = [k for k, v in registries.items() if given & v]
        if not kinds:
            continue  # not a registry's names (columns, commands)
        assert any(given == registries[k] for k in kinds), (page, listed)
