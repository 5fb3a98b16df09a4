"""Draw one output in a second process while this one draws the others (``run`` on two cores).

Only where ``fork`` exists, there are at least two cores and this process runs no other thread:
the child inherits the imported modules and the arrays, so starting it costs a few milliseconds,
and it sends back its return value or its exception. Elsewhere the work runs in this process when
its result is asked for.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
from collections.abc import Callable
from typing import Any

from leaderfollower.engine import outputs


def _child(send, function: Callable[..., Any], args: tuple) -> None:
    outputs.detach_for_child()  # the parent records this child's files in its manifest
    try:
        outcome = (True, (function(*args), outputs.written_in_child()))
    except BaseException as error:  # noqa: BLE001 (everything goes back to the parent)
        outcome = (False, error)
    try:
        send.send(outcome)
    except Exception:  # noqa: BLE001 (an exception that cannot be pickled)
        send.send((False, RuntimeError(f"{type(outcome[1]).__name__}: {outcome[1]}")))
    finally:
        send.close()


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

    def result(self) -> Any:
        """Wait for the child and return its value; raise what it raised."""
        if self.process is None:
            return self.function(*self.args)
        try:
            ok, value = self.receive.recv()
            if ok:
                value, written = value
                outputs.adopt(written)
        except EOFError:
            ok, value = False, RuntimeError(f"the process drawing {self.function.__name__} died")
        finally:
            self.process.join()
            self.receive.close()
        if not ok:
            raise value
        return value

    def cancel(self) -> None:
        """Stop the child (after Ctrl-C or an error here); it removes its partial files itself."""
        if self.process is not None and self.process.is_alive():
            self.process.terminate()
            self.process.join()
