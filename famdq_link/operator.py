"""The operator's commands to `famdq fly` while it flies: signals, and command lines on its standard input.

    Ctrl-C / SIGINT, SIGTERM   land now; a second one kills (force-disarm both); a third exits without waiting
    SIGUSR1                    hold at the current point (`kill -USR1 PID` from another terminal or a script)
    console lines on stdin     land (l) · hold (h) · kill (k) · help (?)   — one a line, case-insensitive;
                               blank lines and lines starting with # are ignored

`land` and `kill` typed are the first and second Ctrl-C (one path, one outcome text); `hold` asks the
supervisor to hover where the vehicle is (a later `land` or Ctrl-C lands from there). A line that is not a
command is answered on stderr with what was typed and the commands; nothing changes.

Why the console is guarded: a process that reads its controlling terminal from the background is stopped by
the kernel (SIGTTIN) — a flight loop frozen in the air. So stdin is read only when it is a pipe or a file, or
a terminal whose foreground process group is ours, and SIGTTIN is ignored while flying (a read in the
background then fails with EIO, and the reader waits and tries again) instead of stopping the whole process.
Signal handlers only count and queue: the loop acts on them between ticks (`take()`), never inside `step()`.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections import deque

COMMANDS = {"land": "land now (as Ctrl-C)",
            "hold": "hold at the current point (then land or Ctrl-C lands from there)",
            "kill": "force-disarm both modules now (as a second Ctrl-C)",
            "help": "list these commands"}
ALIASES = {"l": "land", "h": "hold", "k": "kill", "?": "help"}
BACKGROUND_RETRY_S = 0.5      # chosen: how often a reader put in the background tries the terminal again


class CommandError(ValueError):
    """A console line that is not an operator command (the message names it and lists the commands)."""


def command_list() -> str:
    short = {v: k for k, v in ALIASES.items()}
    return ", ".join(f"{name} ({short[name]})" for name in COMMANDS)


def parse_command(line: str) -> str | None:
    """One console line → a command name of COMMANDS, or None for a blank or # comment line.
    Raises CommandError naming the line for anything else."""
    word = line.strip()
    if not word or word.startswith("#"):
        return None
    name = ALIASES.get(word.lower(), word.lower())
    if name not in COMMANDS:
        raise CommandError(f"unknown operator command {word!r}: one of {command_list()}")
    return name


def console_readable(fd: int) -> tuple[bool, str]:
    """(whether to read operator commands from fd, why). A pipe or a file: yes. A terminal: only when our
    process group is its foreground group (see the module docstring). Closed or invalid: no."""
    try:
        os.fstat(fd)
    except OSError as exc:
        return False, f"no standard input ({exc.strerror or exc})"
    if not os.isatty(fd):
        return True, "a pipe or file"
    try:
        foreground = os.tcgetpgrp(fd)
    except OSError:                          # a terminal, but not our controlling one: no SIGTTIN from it
        return True, "a terminal"
    if foreground != os.getpgrp():
        return False, "started in the background of its terminal"
    return True, "the terminal"


class Operator:
    """Counted Ctrl-C presses (`presses`) and queued commands (`take()`), from signals and the console."""

    def __init__(self):
        self.presses = 0
        self.errors = 0                     # console lines that were not commands
        self._queue: deque[str] = deque()   # appended by handlers / the reader thread, popped by the loop
        self._old = {}
        self._reader = None

    # ---- signals ---------------------------------------------------------------------------------
    def install(self) -> None:
        handlers = {signal.SIGINT: self._on_stop_signal, signal.SIGTERM: self._on_stop_signal,
                    signal.SIGUSR1: self._on_hold_signal, signal.SIGTTIN: signal.SIG_IGN}
        for sig, handler in handlers.items():
            self._old[sig] = signal.signal(sig, handler)

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()

    def _on_stop_signal(self, signum, frame):
        self.presses += 1

    def _on_hold_signal(self, signum, frame):
        self._queue.append("hold")

    # ---- the console -----------------------------------------------------------------------------
    def start_console(self, stream=None, err=None) -> str:
        """Read command lines from `stream` (default: stdin's bytes) on a daemon thread, answers to `err`
        (default stderr). Returns why it reads or why not (console_readable)."""
        if stream is None:
            ok, why = console_readable(0)
            if not ok:
                return why
            stream = sys.stdin.buffer
        else:
            why = "the given stream"
        self._reader = threading.Thread(target=self._read, args=(stream, err or sys.stderr),
                                        name="famdq-operator-console", daemon=True)
        self._reader.start()
        return why

    def _read(self, stream, err) -> None:
        stop = threading.Event()            # never set: a timed wait, not a busy retry
        while True:
            try:
                raw = stream.readline()
            except OSError:                 # EIO: read from the background (SIGTTIN ignored) — wait, retry
                stop.wait(BACKGROUND_RETRY_S)
                continue
            except ValueError:              # the stream was closed under us
                return
            if not raw:                     # end of input: the console is gone, signals still work
                return
            line = raw.decode(errors="replace") if isinstance(raw, bytes) else raw
            try:
                name = parse_command(line)
            except CommandError as exc:
                self.errors += 1
                print(f"famdq fly: {exc}", file=err, flush=True)
                continue
            if name == "help":
                print("famdq fly: operator commands: " + "; ".join(f"{k} — {v}" for k, v in COMMANDS.items()),
                      file=err, flush=True)
            elif name == "land":
                self.presses = max(self.presses, 1)
            elif name == "kill":
                self.presses = max(self.presses, 2)
            elif name is not None:
                self._queue.append(name)

    def take(self) -> list[str]:
        """The queued commands other than land/kill (those are `presses`), oldest first; empties the queue."""
        out = []
        while self._queue:
            out.append(self._queue.popleft())
        return out
