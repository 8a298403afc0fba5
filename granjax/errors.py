"""The errors granjax raises for bad input, JAX-free so that every front end can import them.

A :class:`SceneError` says in one line what cannot be done and names, in ``field``, the
argument it is about (``"n_grains"``, ``"dt"``, ``"dtype"``, ...). Where its words name that
argument, the name is a :class:`Field` among the message's pieces, and where it ends with what
to do, the advice is a key of :data:`ADVICE`: a front end (the ``granjax`` command) then
names its own option and words its own advice, without reading the message's text.
"""
from __future__ import annotations

from typing import Optional, Union

# What to do about an error, in the Python API's words. An error carries the key (``advice``);
# its message ends with the text.
ADVICE = {
    "smaller_dt": "Use a smaller dt or dt=None for the automatic rule",
    "float64": "Use dtype='float64' (or allow_coarse_float32=True to run anyway)",
    "snapshots": ("run with snapshots (granjax.run(..., record=granjax.Record(snapshots=True)) or "
                  "granjax run --snapshots)"),
    # a run that went unstable (granjax.SimulationError)
    "unstable_dt": "a smaller dt (or the automatic rule) usually cures this",
    "deep_overlap": ("at strong drives this soft material crushes grains nearly through each other whatever "
                     "the dt (docs/numerics.md, 'deep overlaps are physics'); a larger fault_overlap relaxes "
                     "the limit"),
}


class Field(str):
    """The name of an argument inside a message (a piece of a :class:`SceneError`)."""


class SceneError(ValueError):
    """The scene or request as asked for cannot be built or run (bad user input).

    Args:
        pieces: the message, one line in the library's terms: text, and the names of
            arguments as :class:`Field` pieces (``Field("n_grains"), " must be positive"``).
        field: the argument (or arguments, a tuple) the error is about, when there is one.
        advice: a key of :data:`ADVICE`; its text ends the message.

    ``reason`` is the message without the advice.
    """

    def __init__(self, *pieces: str, field: Optional[Union[str, tuple]] = None, advice: Optional[str] = None):
        self.pieces, self.field, self.advice = pieces, field, advice
        self.reason = "".join(pieces)
        super().__init__(self.reason if advice is None else f"{self.reason} {ADVICE[advice]}")
