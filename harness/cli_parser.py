"""argparse, with a bad command line said in one line and every option's default shown.

argparse's own `error` prints the whole usage block and then the message: for `reboot
train` a dozen lines before the one that matters. Here the message comes alone, after the
command it belongs to and where its usage is; exit status 2 as before. Sub-parsers inherit
the class (argparse makes them with `type(parent)`), and with it the help formatter, which
appends "(default: ...)" to an option whose help does not say its default already. Also
the two helpers the command handlers share: `notice` and `run_check`.
"""

from __future__ import annotations

import argparse
import sys


class _Defaults(argparse.HelpFormatter):
    def _get_help_string(self, action):
        text = action.help or ""
        if (not action.option_strings or "default" in text or action.required
                or action.default is argparse.SUPPRESS
                or isinstance(action, argparse._HelpAction)):
            return text
        shown = ("off" if action.default is False and action.nargs == 0
                 else "none" if action.default in (None, [])
                 else "%(default)s")
        return f"{text} (default: {shown})".strip()


class Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Defaults)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        message = " ".join(message.split())
        self.exit(2, f"{self.prog}: {message} (usage: {self.prog} --help)\n")


def notice(cmd: str, what: str) -> None:
    """Before work whose first call compiles for long: say so (stdout, flushed)."""
    print(f"reboot {cmd}: {what} (compiling first: a minute or more on a CPU) ...", flush=True)


def run_check(cmd: str, check, *args) -> int:
    """A command on a finished RUN_DIR: a bad directory or argument is one line, exit 2."""
    try:
        check(*args)
    except (ValueError, FileNotFoundError) as e:
        print(f"reboot {cmd}: {e}", file=sys.stderr)
        return 2
    return 0
