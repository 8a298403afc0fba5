"""The errors granjax raises for bad input, JAX-free so that every front end can import them.

A :class:`SceneError` says in one line what cannot be done and names, in ``field``, the
argument it is about (``"n_grains"``, ``"dt"``, ``"dtype"``, ...), so that a front end (the
``granjax`` command) can name its own option for that argument without rewording the message.
"""
from __future__ import annotations

from typing import Optional


class SceneError(ValueError):
    """The scene or request as asked for cannot be built or run (bad user input).

    Args:
        message: one line, in the library's terms.
        field: the argument the error is about, when there is one.
    """

    def __init__(self, message, *, field: Optional[str] = None):
        super().__init__(message)
        self.field = field
