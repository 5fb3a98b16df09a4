"""Draw one output in a second process while this one draws the others (``run`` on two cores).

Only where ``fork`` exists, there are at least two cores and this process runs no other thread:
the child inherits the imported modules and the arrays, so starting it costs a few milliseconds,
and it sends back its return value or its exception, with the files it wrote. Elsewhere the work
runs in this process when its result is asked for.

The parent records the child's files in its output folder's manifest whatever the outcome, so a
command that fails removes them with its own (and one that is interrupted lists them). A child
stopped before it could send that list removes its files itself, and exits without a traceback.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import threading
from collections.abc import Callable
from typing import Any

from leaderfollower.engine import outputs

CANCEL_WAIT = 10.0
"""Seconds :meth:`Background.cancel` waits for a stopped child to report before killing it."""


def _stop(number: int, frame: object) -> None:
    raise KeyboardInterrupt


def _child(send, function: Callable[..., Any], args: tuple) -> None:
    outputs.detach_for_child()  # the parent records this child's files in its manifest
    sent = False
    try:
        signal.signal(signal.SIGTERM, _stop)  # cancel() stops the child as Ctrl-C would
        try:
            outcome = (True, function(*args))
        except BaseException as error:  # noqa: BLE001 (everything goes back to the parent)
            outcome = (False, error)
        written = outputs.written_in_child()
        try:
            send.send((*outcome, written))
        except Exception:  # noqa: BLE001 (an exception that cannot be pickled)
            send.send((False, RuntimeError(f"{type(outcome[1]).__name__}: {outcome[1]}"), written))
        sent = True
        send.close()
    except BaseException:  # noqa: BLE001 (stopped while sending: the parent never learns of the files)
        if not sent:
            for path in outputs.written_in_child():
                with contextlib.suppress(OSError):
                    path.unlink()
        os._exit(1)  # quietly: multiprocessing would print the traceback of the stop


class Background:
    """``function(*args)`` running in a child process (or deferred, without ``fork``)."""

    def __init__(self, function: Callable[..., Any], *args: Any) -> None:
        self.function, self.args = function, args
        self.process = None
        self.receive = None
        forkable = "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1
        if forkable and (os.cpu_count() or 1) >= 2:  # never fork a process with threads: they could hold locks
            context = multiprocessing.get_context("fork")
            self.receive, send = context.Pipe(duplex=False)
            self.process = context.Process(target=_child, args=(send, function, args), daemon=True)
            self.process.start()
            send.close()

    def _receive(self) -> tuple[bool, Any]:
        """The child's outcome, after recording the files it wrote in the active manifest."""
        try:
            ok, value, written = self.receive.recv()
        except (EOFError, OSError):
            return False, RuntimeError(f"the process drawing {self.function.__name__} died")
        outputs.adopt(written)
        return ok, value

    def result(self) -> Any:
        """Wait for the child and return its value; raise what it raised."""
        if self.process is None:
            return self.function(*self.args)
        try:
            ok, value = self._receive()
        except BaseException:  # Ctrl-C or SIGTERM while waiting: the child is stopped as after an error
            self.cancel()
            raise
        self.process.join()
        self.receive.close()
        if not ok:
            raise value
        return value

    def cancel(self) -> None:
        """Stop the child (after Ctrl-C or an error here) and record the files it wrote, so the
        command's rollback removes them; a child that cannot report removes them itself."""
        if self.process is None:
            return
        if self.process.is_alive():
            self.process.terminate()
        try:
            if self.receive.poll(CANCEL_WAIT):
                with contextlib.suppress(Exception):  # a report cut short, a file gone: nothing to record
                    self._receive()
        finally:
            if self.process.is_alive():
                self.process.join(CANCEL_WAIT)
            if self.process.is_alive():
                self.process.kill()
            self.process.join()
            self.receive.close()
