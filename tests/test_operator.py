"""famdq_link.operator: the operator's console commands and signals for `famdq fly`."""

import os
import signal
import time

import pytest

from famdq_link.operator import COMMANDS, CommandError, Operator, console_readable, parse_command


@pytest.mark.parametrize("line, name", [("land\n", "land"), ("  HOLD ", "hold"), ("k", "kill"), ("?", "help"),
                                        ("L\r\n", "land"), ("", None), ("   \n", None), ("# a note", None)])
def test_parse_command(line, name):
    assert parse_command(line) == name


def test_unknown_command_names_the_line_and_the_commands():
    with pytest.raises(CommandError) as e:
        parse_command("takeoff now\n")
    assert "'takeoff now'" in str(e.value)
    for name in COMMANDS:
        assert name in str(e.value)


def _wait(cond, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return False


def test_console_lines_become_presses_and_commands(tmp_path):
    r, w = os.pipe()
    errors = tmp_path / "err.txt"
    op = Operator()
    with open(errors, "w") as err:
        assert op.start_console(r, err) == "the given file descriptor"
        os.write(w, b"hold\nbogus\n# nothing\nhelp\n")
        assert _wait(lambda: op.errors == 1 and op._queue)
        assert op.presses == 0 and op.take() == ["hold"] and op.take() == []
        os.write(w, b"l\nhold\nland\n")     # land, hold, land again: each handed over, none is a kill
        assert _wait(lambda: len(op._queue) == 3)
        assert op.take() == ["land", "hold", "land"] and op.presses == 0
        assert op.taken == ["hold", "land", "hold", "land"]
        os.write(w, b"kill\n")                  # = a second Ctrl-C
        assert _wait(lambda: op.presses == 2)
        assert op.take() == []
        os.write(w, b"ho")                     # a line in two reads
        time.sleep(0.05)
        os.write(w, b"ld\n" + b"x" * 2000)      # and a run without a newline: one bad line, nothing else
        assert _wait(lambda: op._queue and op.errors == 2)
        assert op.take() == ["hold"]
        os.close(w)                            # end of input: the reader ends
        op._reader.join(5.0)
        assert not op._reader.is_alive()
        os.close(r)
    text = errors.read_text()
    assert "unknown operator command 'bogus'" in text and "operator commands: land" in text


def test_stop_console_ends_the_reader_while_input_is_open():
    r, w = os.pipe()
    op = Operator()
    try:
        op.start_console(r)
        assert op._reader.is_alive()
        op.stop_console()
        assert not op._reader.is_alive()
    finally:
        os.close(r)
        os.close(w)


def test_sigusr1_holds_and_sigint_counts_presses():
    before = signal.getsignal(signal.SIGINT)     # Python's default_int_handler, or SIG_IGN when started in the background
    op = Operator()
    op.install()
    try:
        os.kill(os.getpid(), signal.SIGUSR1)
        assert _wait(lambda: op._queue)
        assert op.take() == ["hold"]
        os.kill(os.getpid(), signal.SIGINT)
        assert _wait(lambda: op.presses == 1)
        assert signal.getsignal(signal.SIGTTIN) is signal.SIG_IGN     # a background read fails, never stops us
    finally:
        op.restore()
    assert signal.getsignal(signal.SIGINT) is before                   # put back as it was


def test_console_readable_for_files_pipes_and_terminals(tmp_path):
    with open(os.devnull, "rb") as f:
        assert console_readable(f.fileno()) == (True, "a pipe or file")
    r, w = os.pipe()
    try:
        assert console_readable(r) == (True, "a pipe or file")
    finally:
        os.close(r)
        os.close(w)
    master, slave = os.openpty()               # a terminal that is not our controlling one: safe to read
    try:
        assert console_readable(slave) == (True, "a terminal")
    finally:
        os.close(master)
        os.close(slave)
    assert console_readable(9999)[0] is False
