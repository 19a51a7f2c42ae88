"""The operator's commands to `famdq fly` while it flies: signals, and command lines on its standard input.

    Ctrl-C / SIGINT, SIGTERM   land now; a second one kills (force-disarm both); a third exits without waiting
    SIGUSR1                    hold at the current point (`kill -USR1 PID` from another terminal or a script)
    console lines on stdin     land (l) · hold (h) · kill (k) · help (?)   — one a line, case-insensitive;
                               blank lines and lines starting with # are ignored

`kill` typed is a second Ctrl-C (one path: force-disarm both); `hold` asks the supervisor to hover where the
vehicle is, `land` to land from where it is — each as often as the operator likes (land, hold, land again).
Neither overrides a failsafe already flying the vehicle down. A line that is not a command is answered on
stderr with what was typed and the commands; nothing changes.

Why the console is guarded: a process that reads its controlling terminal from the background is stopped by
the kernel (SIGTTIN) — a flight loop frozen in the air. So stdin is read only when it is a pipe or a file, or
a terminal whose foreground process group is ours, and SIGTTIN is ignored while flying (a read in the
background then fails with EIO, and the reader waits and tries again) instead of stopping the whole process.
Signal handlers only count and queue: the loop acts on them between ticks (`take()`), never inside `step()`.
"""

from __future__ import annotations

import errno
import os
import select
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
CONSOLE_POLL_S = 0.25         # chosen: the reader's wait for input, so that it can be stopped (4 wake-ups a second)
MAX_LINE_BYTES = 1024         # chosen: a longer run without a newline is answered as one (bad) line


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
    """Counted Ctrl-C presses (`presses`) and queued commands (`take()`), from signals and the console.
    The queue is a deque: the reader thread and signal handlers append, the ticking thread pops."""

    def __init__(self):
        self.presses = 0
        self.errors = 0                     # console lines that were not commands
        self.taken: list[str] = []          # every command handed to the loop so far
        self._queue: deque[str] = deque()   # appended by handlers / the reader thread, popped by the loop
        self._old = {}
        self._reader = None
        self._stop = threading.Event()      # set by stop_console()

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
    def start_console(self, fd: int | None = None, err=None) -> str:
        """Read command lines from file descriptor `fd` (default: stdin, 0) on a daemon thread, answers to
        `err` (default stderr). Returns why it reads or why not (console_readable).
        Raw os.read, not sys.stdin: a daemon thread blocked inside a buffered reader holds its lock, and the
        interpreter's shutdown then aborts on it ("could not acquire lock for <stdin>", seen here)."""
        if fd is None:
            ok, why = console_readable(0)
            if not ok:
                return why
            fd = 0
        else:
            why = "the given file descriptor"
        self._reader = threading.Thread(target=self._read, args=(fd, err or sys.stderr),
                                        name="famdq-operator-console", daemon=True)
        self._reader.start()
        return why

    def _read(self, fd: int, err) -> None:
        pending = b""
        while not self._stop.is_set():
            try:                            # a timed wait, so that stop_console() ends the thread
                ready, _, _ = select.select([fd], [], [], CONSOLE_POLL_S)
                if not ready:
                    continue
                chunk = os.read(fd, 4096)
            except OSError as exc:
                if exc.errno == errno.EIO:  # read from the background (SIGTTIN ignored): wait, retry
                    self._stop.wait(BACKGROUND_RETRY_S)
                    continue
                return                      # closed under us
            except ValueError:              # select on a closed descriptor
                return
            if not chunk:                   # end of input: the console is gone, signals still work
                return
            pending += chunk
            *lines, pending = pending.split(b"\n")
            if len(pending) > MAX_LINE_BYTES:    # no newline in sight: not a command line
                lines.append(pending)
                pending = b""
            for raw in lines:
                self._on_line(raw.decode(errors="replace"), err)

    @property
    def console_reading(self) -> bool:
        """True while the console reader thread runs (it ends at end of input or stop_console)."""
        return self._reader is not None and self._reader.is_alive()

    def stop_console(self, timeout_s: float = 1.0) -> None:
        """End the reader thread (at most CONSOLE_POLL_S later); the queue keeps what it read."""
        self._stop.set()
        if self._reader is not None:
            self._reader.join(timeout_s)

    def _on_line(self, line: str, err) -> None:
        try:
            name = parse_command(line)
        except CommandError as exc:
            self.errors += 1
            print(f"famdq fly: {exc}", file=err, flush=True)
            return
        if name == "help":
            print("famdq fly: operator commands: " + "; ".join(f"{k} — {v}" for k, v in COMMANDS.items()),
                  file=err, flush=True)
        elif name == "kill":
            self.presses = max(self.presses, 2)
        elif name is not None:
            self._queue.append(name)

    def take(self) -> list[str]:
        """The queued commands ("land", "hold"; a kill is `presses`), oldest first; empties the queue.
        Everything taken is also kept in `taken` (the outcome says the operator intervened)."""
        out = []
        while self._queue:
            out.append(self._queue.popleft())
        self.taken += out
        return out
