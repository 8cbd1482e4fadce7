"""Operator input for `reboot record`: each control step, what the operator asks for.

A source's `read()` returns an `Intent`: a wrist move (x, y, z, each in [-1, 1] of the
pick-up's `wrist_step`), a grasp change (in steps of the open-to-closed synergy, + closes)
and a success mark (True / False when the operator pressed one, else None). Sources never
block: a control step that finds no input gets the zero intent, so the loop keeps its rate.

Keys (the keyboard, and scripts, which replay the same keys step by step):
    a / d   wrist -x / +x        s / w   wrist -y / +y        f / r   wrist down / up
    c / o   close / open the grasp one step                 y / n   mark success / failure
A held key repeats at the terminal's rate, so holding `d` moves the wrist continuously.
"""

from __future__ import annotations

import contextlib
import os
import select
import sys
from typing import NamedTuple

import numpy as np

INPUTS = ("keyboard", "spacemouse", "script")
_MOVES = {"a": (0, -1), "d": (0, 1), "s": (1, -1), "w": (1, 1), "f": (2, -1), "r": (2, 1)}
KEYS_HELP = ("a/d wrist -x/+x, s/w -y/+y, f/r down/up, c/o close/open, y/n mark "
             "success/failure")
SPACEMOUSE_DEADZONE = 0.1  # |axis| below this reads as no move (a puck never rests at 0)


class Intent(NamedTuple):
    move: np.ndarray  # (3,) wrist x, y, z in [-1, 1] of wrist_step
    grasp: float  # synergy steps: > 0 closes, < 0 opens
    success: bool | None  # an operator's mark this step, None when none


IDLE = Intent(np.zeros(3), 0.0, None)


def parse_keys(keys: str) -> Intent:
    """The keys pressed since the last step -> one Intent (moves sum, then clip to [-1, 1];
    the last y/n pressed wins; other keys are ignored)."""
    move = np.zeros(3)
    grasp, success = 0.0, None
    for k in keys.lower():
        if k in _MOVES:
            axis, sign = _MOVES[k]
            move[axis] += sign
        elif k in "co":
            grasp += 1.0 if k == "c" else -1.0
        elif k in "yn":
            success = k == "y"
    return Intent(np.clip(move, -1.0, 1.0), grasp, success)


class ScriptedKeys:
    """Replays keys, one string a control step (a rehearsal, or a test): `lines[i]` holds the
    keys of step i counted over the whole session; after the last line, no input."""

    def __init__(self, lines):
        self._lines, self._i = list(lines), 0

    @classmethod
    def from_file(cls, path) -> "ScriptedKeys":
        with open(path) as f:
            return cls(line.rstrip("\n") for line in f)

    def read(self) -> Intent:
        keys = self._lines[self._i] if self._i < len(self._lines) else ""
        self._i += 1
        return parse_keys(keys)

    def close(self):
        pass


class TerminalKeys:
    """Keys from this terminal without Enter: stdin in cbreak mode (no echo, no line
    buffer) read without blocking; `close()` gives the terminal back as it was."""

    def __init__(self, stream=None):
        import termios
        import tty

        self._fd = (stream or sys.stdin).fileno()
        if not os.isatty(self._fd):
            raise ValueError("--input keyboard: stdin is not a terminal (use --input script "
                             "--script FILE to replay keys)")
        self._saved = termios.tcgetattr(self._fd)
        tty.setcbreak(self._fd)

    def read(self) -> Intent:
        keys = []
        while select.select([self._fd], [], [], 0)[0]:
            chunk = os.read(self._fd, 64)
            if not chunk:
                break
            keys.append(chunk.decode(errors="ignore"))
        return parse_keys("".join(keys))

    def close(self):
        import termios
        termios.tcsetattr(self._fd, termios.TCSADRAIN, self._saved)


class SpaceMouse:
    """A 3-D mouse through `pyspacemouse` (the optional extra `spacemouse`): the puck's
    translation moves the wrist (past a dead zone), the left button closes and the right
    one opens the grasp while held. It has no success mark: the sim twin's report, or a
    keyboard session, labels success."""

    def __init__(self):
        try:
            import pyspacemouse
        except ImportError:
            raise ValueError("--input spacemouse: the pyspacemouse package is not installed "
                             "(pip install 'reboot-harness[spacemouse]'; allowed inputs: "
                             f"{', '.join(INPUTS)})") from None
        if not pyspacemouse.open():
            raise ValueError("--input spacemouse: no 3-D mouse found (is it plugged in and "
                             "readable by this user?)")
        self._dev = pyspacemouse

    def read(self) -> Intent:
        s = self._dev.read()
        move = np.array([s.x, s.y, s.z], np.float64)
        move = np.where(np.abs(move) < SPACEMOUSE_DEADZONE, 0.0, np.clip(move, -1.0, 1.0))
        pressed = getattr(s, "buttons", None) or getattr(s, "button", None) or []
        buttons = list(pressed) + [0, 0]
        return Intent(move, float(bool(buttons[0])) - float(bool(buttons[1])), None)

    def close(self):
        with contextlib.suppress(Exception):
            self._dev.close()


def open_source(kind: str, script=None):
    """-> the input source `kind` names (INPUTS); ValueError, one line, when it cannot be."""
    if kind not in INPUTS:
        raise ValueError(f"--input {kind!r}: allowed {', '.join(INPUTS)}")
    if kind == "script":
        if script is None:
            raise ValueError("--input script: --script FILE is required (one line of keys a "
                             "control step)")
        try:
            return ScriptedKeys.from_file(script)
        except OSError as e:
            raise ValueError(f"--script {script}: {e.strerror}") from None
    return SpaceMouse() if kind == "spacemouse" else TerminalKeys()
