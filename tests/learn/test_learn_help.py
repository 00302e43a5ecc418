"""Every option of every `trackd learn` verb says what it does."""

import argparse

from trackd.cli import build_parser


def test_every_learn_option_has_a_help_text():
    parser = build_parser([])
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    learn = sub.choices["learn"]
    verbs = next(a for a in learn._actions if isinstance(a, argparse._SubParsersAction))
    missing = [
        f"learn {verb} {'/'.join(action.option_strings) or action.dest}"
        for verb, p in verbs.choices.items()
        for action in p._actions
        if not isinstance(action, argparse._HelpAction) and not action.help
    ]
    assert missing == []
