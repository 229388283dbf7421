"""Stopping signals: SIGINT, SIGTERM and SIGHUP all stop a command the way Ctrl-C does.

Python turns SIGINT into KeyboardInterrupt, an exception that unwinds the stack: every
`atomic_output` removes its temporary file, the worker process of a split precompute is stopped
and the shared-memory segments are unlinked (atmos_warp.parallel), and nothing half-written
is left. SIGTERM (`kill`, `timeout`, a batch scheduler) and SIGHUP (a closed terminal or ssh
session) would instead end the process on the spot, by the kernel's default action, leaving
`.partial` files and /dev/shm segments behind. `handle_stopping_signals` makes all three raise
`StopSignal`, a KeyboardInterrupt that remembers its signal, so that one path (the cleanup the
SIGINT case already had) serves them all; `exit_status` gives the shell's status for it,
128 + the signal number (130, 143, 129). The CLI's main calls it first.

The handler raises once: a second stopping signal while the first one's cleanup runs is ignored,
so that it cannot cut the cleanup short (SIGKILL still ends the process at once). A signal can
arrive where Python cannot raise (a __del__ or a garbage-collector callback, such as JAX's): the
exception is then swallowed, so the handler also records the signal, and `raise_if_stopped`
raises it again at the points that matter: before an output is committed (atomic_io), before a
split kernel launch (parallel), and when the command returns (the CLI's main). Such a swallowed
StopSignal is not printed, and the handler is armed again.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading

#: The signals that stop a command, each handled like Ctrl-C.
STOPPING_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class StopSignal(KeyboardInterrupt):
    """A stopping signal arrived; raised in the main thread by the handler, caught by the CLI."""

    def __init__(self, signal_number: int) -> None:
        super().__init__(signal.Signals(signal_number).name)
        self.signal_number = int(signal_number)


#: The stopping signal received inside `handle_stopping_signals`, if any.
_received: list[int] = []


def _raise_once(signal_number: int, frame) -> None:
    for stopping in STOPPING_SIGNALS:
        signal.signal(stopping, signal.SIG_IGN)
    _received.append(int(signal_number))
    raise StopSignal(signal_number)


#: The unraisable hook before `handle_stopping_signals` (it gets every other unraisable exception).
_previous_unraisable_hook = [sys.unraisablehook]


def _swallowed(unraisable) -> None:
    """sys.unraisablehook: a StopSignal raised where Python cannot propagate it is recorded, not printed."""
    if isinstance(unraisable.exc_value, StopSignal):
        for stopping in STOPPING_SIGNALS:  # raised again by raise_if_stopped, and by the next signal
            signal.signal(stopping, _raise_once)
        return
    _previous_unraisable_hook[0](unraisable)


def handle_stopping_signals() -> None:
    """From now on, SIGINT, SIGTERM and SIGHUP raise StopSignal in the main thread (the CLI's main calls it first).

    The handlers stay until the process ends: a signal after the command's work, while Python
    shuts down (atexit unlinks the shared memory), must not kill it by the default action
    either. Outside the main thread (where Python cannot set handlers) it changes nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        return
    _received.clear()
    if sys.unraisablehook is not _swallowed:
        _previous_unraisable_hook[0] = sys.unraisablehook
        sys.unraisablehook = _swallowed
    for stopping in STOPPING_SIGNALS:
        signal.signal(stopping, _raise_once)


def ignore_stopping_signals() -> None:
    """For helper processes whose parent handles the signals and stops them (the precompute worker).

    Also unblocks them, for a process started inside `stopping_signals_blocked`.
    """
    for stopping in STOPPING_SIGNALS:
        signal.signal(stopping, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOPPING_SIGNALS)


@contextlib.contextmanager
def stopping_signals_blocked():
    """Inside, the stopping signals wait (pending) instead of arriving; they arrive on leaving.

    A process started inside inherits them blocked (across exec), so that it can choose to
    ignore them before any can kill it.
    """
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, STOPPING_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def raise_if_stopped() -> None:
    """Raise StopSignal if a stopping signal was received (its first raise may have been swallowed)."""
    if _received:
        raise StopSignal(_received[0])


def stopping_signal_received() -> int | None:
    """The stopping signal received inside `handle_stopping_signals`, or None."""
    return _received[0] if _received else None


def stopping_signal_behind(error: BaseException) -> int | None:
    """The number of the signal that stopped the command with `error`, or None if none did.

    `error` is the StopSignal itself, a plain KeyboardInterrupt (Ctrl-C outside the handler), or
    a library's wrapping of the StopSignal: JAX turns an exception raised in a callback (the
    fit's Warp gradients) into a ValueError that keeps only its text, so a signal received
    inside `handle_stopping_signals` counts whatever the exception that reaches the caller.
    """
    if isinstance(error, StopSignal):
        return error.signal_number
    if isinstance(error, KeyboardInterrupt):
        return int(signal.SIGINT)
    return stopping_signal_received()


def exit_status(signal_number: int) -> int:
    """The shell's exit status of a process stopped by this signal: 128 + its number (130, 143, 129)."""
    return 128 + int(signal_number)


def signal_name(signal_number: int) -> str:
    """'SIGTERM', 'SIGHUP', 'SIGINT'."""
    return signal.Signals(signal_number).name
