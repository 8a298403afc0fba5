"""SIGINT and SIGTERM during a command: one line, the workers ended, exit 128 + the signal."""
from __future__ import annotations

import os
import sys


class Interrupts:
    """SIGINT and SIGTERM at any moment of a command (JAX compiling included): one line on
    stderr, the worker processes ended, exit 128 + the signal (130, 143).

    Why not Python's KeyboardInterrupt: it is raised wherever the main thread next runs Python
    code, which may be a garbage-collection callback of XLA (there it is swallowed with a
    traceback and the run goes on) or the end of a long compilation; and a return from main()
    then finalises the interpreter while XLA's threads still run, which can segfault. Here the
    Python handlers do nothing: the signal's number wakes a watcher thread
    (``signal.set_wakeup_fd``), which writes the line and leaves by ``os._exit``. A file being
    written stays under its ``.partial`` name (removed at the next start); a finished one is
    whole (written by rename). ``note``: a function giving the command's words after
    "interrupted" (a sweep: how many points are stored)."""

    active = None  # the instance main() installed, if any

    def __init__(self, command=None):
        self.command, self.note, self._old = command, None, None

    def __enter__(self):
        import signal
        import socket
        import threading

        if threading.current_thread() is not threading.main_thread():
            return self  # handlers can only be set from the main thread
        self._read, self._write = socket.socketpair()
        self._write.setblocking(False)
        self._old_fd = signal.set_wakeup_fd(self._write.fileno(), warn_on_full_buffer=False)
        self._old = {sig: signal.signal(sig, lambda *_: None) for sig in (signal.SIGINT, signal.SIGTERM)}
        threading.Thread(target=self._watch, name="granjax-interrupts", daemon=True).start()
        Interrupts.active = self
        return self

    def __exit__(self, *exc):
        import signal

        if self._old is not None:
            for sig, handler in self._old.items():
                signal.signal(sig, handler)
            signal.set_wakeup_fd(self._old_fd)
            self._write.close()  # the watcher reads the end of its socket and returns
            Interrupts.active = None

    def _watch(self):
        import signal

        while True:
            try:
                data = self._read.recv(64)
            except OSError:
                return
            if not data:
                self._read.close()
                return
            for signum in data:
                if signum in (signal.SIGINT, signal.SIGTERM):
                    self.leave(signum)

    def leave(self, signum):
        """Write the line, end the worker processes, exit 128 + ``signum`` (no finalisation)."""
        import multiprocessing
        import signal

        try:
            note = self.note() if self.note is not None else ""
        except Exception:  # noqa: BLE001 (the line must come whatever the note does)
            note = ""
        name = f"granjax {self.command}" if self.command else "granjax"
        how = "" if signum == signal.SIGINT else f" ({signal.Signals(signum).name})"
        for child in multiprocessing.active_children():
            child.terminate()
        try:
            sys.stdout.flush()
            sys.stderr.write(("\n" if sys.stderr.isatty() else "") + f"{name}: interrupted{how}{note}\n")
            sys.stderr.flush()
        finally:
            os._exit(128 + signum)


def on_interrupt(note):
    """Let the line of an interrupt say ``note()`` after "interrupted" (when main() watches)."""
    if Interrupts.active is not None:
        Interrupts.active.note = note
