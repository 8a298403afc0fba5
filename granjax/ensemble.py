"""The runs behind one estimate of the damping over seeds: :class:`Ensemble`.

One vocabulary for every estimator of b over seeds (:mod:`granjax.sensitivity`,
:mod:`granjax.design`, :mod:`granjax.cavity_design`): the ``seeds`` of the beds, the
``spinup`` cycles a seed's bed runs once at the base parameters before its members are made
from it, the ``settle`` cycles each member runs before the average (dropped), and the
``average`` whole cycles b is averaged over. JAX-free: a front end can make one before JAX starts.
"""
from __future__ import annotations

import dataclasses
import operator

from .errors import Field, SceneError

# The keywords an Ensemble replaces, and the field that holds each.
ENSEMBLE_KEYWORDS = {"seeds": "seeds", "spinup": "spinup", "discard": "settle", "settle": "settle",
                     "average": "average"}


def _whole(value):
    """``value`` as an int where it is a whole number (int or NumPy integer, not a bool), else None."""
    if isinstance(value, bool):
        return None
    try:
        return operator.index(value)
    except TypeError:
        return None


def _seeds(value) -> tuple:
    """A count K (seeds 0..K-1) or the seeds themselves, as a tuple of ints; refused unless at
    least 2, distinct and non-negative."""
    count = _whole(value)
    if count is not None:
        seeds = tuple(range(count))
    else:
        try:
            seeds = tuple(_whole(s) for s in value)
        except TypeError:
            seeds = (None,)
    if None in seeds or len(seeds) < 2 or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise SceneError("an ensemble needs at least 2 distinct non-negative ", Field("seeds"),
                         f" (a count or the seeds), got {value!r}", field="seeds")
    return seeds


@dataclasses.dataclass(frozen=True)
class Ensemble:
    """The runs behind one estimate: the seeds of the beds and the cycles each one runs.

    Checked when made (a SceneError naming the field). The seeds and both cycle counts have no
    defaults: how long a bed must settle depends on the scene (a fresh cavity bed settles in a
    few cycles, a perturbed copy of the paper's bed needs about twelve), so an ensemble that
    forgot them would measure a transient. Fields:
        seeds: a count K (seeds 0..K-1) or the seeds themselves; at least 2, distinct, >= 0.
        settle: the cycles each member runs before the average, dropped: a fresh bed settling
            from its seeded start (the cavity), or a perturbed copy answering its change (the
            paper scene, where the command line calls it ``--discard``); >= 0.
        average: the whole cycles b is averaged over after ``settle``; >= 1.
        spinup: the cycles a seed's bed runs once at the base parameters before the members
            are made from it (the paper scene's common random numbers); 0 where every member
            is made afresh from its seed (the cavity).
    """

    seeds: tuple
    settle: int
    average: int
    spinup: int = 0

    def __post_init__(self):
        object.__setattr__(self, "seeds", _seeds(self.seeds))
        for name, least in (("settle", 0), ("average", 1), ("spinup", 0)):
            value = getattr(self, name)
            whole = _whole(value)
            if whole is None or whole < least:
                raise SceneError(Field(name), f" must be a whole number of cycles >= {least}, got {value!r}",
                                 field=name)
            object.__setattr__(self, name, whole)

    @property
    def cycles(self) -> int:
        """The cycles each member runs: ``settle + average``."""
        return self.settle + self.average

    def as_dict(self) -> dict:
        """The ensemble as plain JSON values (:meth:`from_dict` makes it again)."""
        return {"seeds": list(self.seeds), "settle": self.settle, "average": self.average, "spinup": self.spinup}

    @classmethod
    def from_dict(cls, values: dict) -> "Ensemble":
        """The ensemble of :meth:`as_dict`'s ``values`` (checked as when made)."""
        return cls(**values)


def refuse_loose_keywords(options: dict, where: str) -> None:
    """Refuse (SceneError naming the keyword) the loose ``seeds``/``spinup``/``discard``/
    ``settle``/``average`` among ``options``: ``where`` takes an ``ensemble=`` instead."""
    for name in options:
        if name in ENSEMBLE_KEYWORDS:
            raise SceneError(f"{where} takes its seeds and cycles as ensemble=Ensemble(...): give "
                             f"{ENSEMBLE_KEYWORDS[name]}= there, not ", Field(name), "=", field=name)
