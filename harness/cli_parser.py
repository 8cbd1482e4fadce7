"""argparse, with a bad command line said in one line.

argparse's own `error` prints the whole usage block and then the message: for `reboot
train` a dozen lines before the one that matters. Here the message comes alone, after the
command it belongs to and where its usage is; exit status 2 as before. Sub-parsers inherit
the class (argparse makes them with `type(parent)`).
"""

from __future__ import annotations

import argparse


class Parser(argparse.ArgumentParser):
    def error(self, message: str):
        message = " ".join(message.split())
        self.exit(2, f"{self.prog}: {message} (usage: {self.prog} --help)\n")
