"""One flag vocabulary for every navfleet command: `--a-b` and `--a_b` are the same flag, and old spellings
stay accepted as hidden aliases of the current name.

    ap = Parser(prog="nav-thing")           # an argparse.ArgumentParser; subparsers inherit the class
    ap.add_argument("--num-envs", ...)      # --num_envs works too (and --no_progress for --no-progress)
    add_alias(ap, "--envs", "--num-envs")   # accepted, not shown in --help

The config dataclasses' flags (`--ppo.max_grad_norm`, `--no-service.resume`) are spelled with underscores,
the hand-written ones (`--eval-workers`) with hyphens; the user need not remember which. Spellings are
rewritten to the registered one before argparse parses (canonical_argv), so the namespace, `--help` and any
later look at argv (nav_learner.resume reads `--no-service.resume`) see one name.
"""
from __future__ import annotations

import argparse
import sys

_ALIASES = "_nav_aliases"


def _key(option: str) -> str:
    return option[2:].replace("-", "_")


def add_alias(parser: argparse.ArgumentParser, alias: str, canonical: str) -> None:
    """`alias` (and its other spelling) means the already registered `canonical`; --help shows only the latter."""
    if canonical not in parser._option_string_actions:
        raise ValueError(f"{parser.prog}: alias {alias} of unknown flag {canonical}")
    aliases = parser.__dict__.setdefault(_ALIASES, {})
    aliases[_key(alias)] = canonical
    if canonical.startswith("--") and isinstance(parser._option_string_actions[canonical],
                                                 argparse.BooleanOptionalAction):
        aliases["no_" + _key(alias)] = "--no-" + canonical[2:]


def canonical_argv(parser: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """argv with each long flag the parser knows under another spelling (or as an alias) renamed to the
    registered name; `--name=value` keeps its value. Tokens after `--` and unknown flags are left alone (a
    subcommand's parser renames its own)."""
    actions, known = parser._option_string_actions, {}
    for opt, action in actions.items():
        if opt.startswith("--"):
            k = _key(opt)
            if k not in known:
                known[k] = opt
            elif known[k] is not None and actions[known[k]] is not action:
                known[k] = None  # two different flags spelled alike: never guess
    known.update(parser.__dict__.get(_ALIASES, {}))
    out = []
    for i, tok in enumerate(argv):
        if tok == "--":
            return out + list(argv[i:])
        if tok.startswith("--") and len(tok) > 2:
            name, eq, value = tok.partition("=")
            if name not in actions and known.get(_key(name)):
                tok = known[_key(name)] + eq + value
        out.append(tok)
    return out


class Parser(argparse.ArgumentParser):
    """An ArgumentParser that reads every spelling of its flags (see the module docstring)."""

    def parse_known_args(self, args=None, namespace=None):
        args = sys.argv[1:] if args is None else list(args)
        return super().parse_known_args(canonical_argv(self, args), namespace)


def typed(parser: argparse.ArgumentParser, argv: list[str]) -> set[str]:
    """The dests of the options typed in argv (any spelling, alias or abbreviation), whatever their defaults: what
    a `--config` file must not override. argv must already parse (parse it first; this repeats the parse with
    every default suppressed and nothing required)."""
    groups = [g for g in parser._mutually_exclusive_groups if g.required]
    saved = [(a, a.default, a.required) for a in parser._actions]
    try:
        for g in groups:
            g.required = False
        for a in parser._actions:
            if a.dest != "help":
                a.default, a.required = argparse.SUPPRESS, False
        ns, _ = parser.parse_known_args(list(argv))
    finally:
        for g in groups:
            g.required = True
        for a, default, required in saved:
            a.default, a.required = default, required
    return set(vars(ns))
