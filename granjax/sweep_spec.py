"""A sweep's specification: :class:`SweepSpec` (the points, the protocol, the seeds and everything
that decides the numbers; a store remembers it and refuses another), the grids that make one
(:func:`grid_spec`, :func:`scaled_grid`) and the check of its options (:func:`check_spec`)."""
from __future__ import annotations

import dataclasses
import json
import math
from typing import Optional, Sequence

import numpy as np

from .constants import DEFAULT_INTEGRATOR, DEFAULT_STEPS_PER_CONTACT, DEFAULT_VARIANT, GRAVITY, PAPER_BOX
from .constants import INTEGRATORS, PAPER_N_GRAINS, VARIANT_NAMES
from .scene import SceneError


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """Everything that decides a sweep's numbers (a store remembers it and refuses another)."""

    frequencies: tuple  # Hz, one per point (fast) or the chain frequencies (slow)
    velocities: tuple  # A omega, cm/s, one per point (fast) or the common velocity ladder (slow)
    protocol: str = "fast"
    discard: int = 30
    average: int = 30
    seed: int = 0
    n_grains: int = PAPER_N_GRAINS
    dtype: str = "float32"
    field_cells: int = 20
    variant: str = DEFAULT_VARIANT  # a reading of the paper, granjax.build.VARIANTS
    # the time stepping (granjax.build.make_scene): the defaults are the library's; README,
    # "Speed against accuracy", names gear at 20 steps a contact as the fast setting for b
    integrator: str = DEFAULT_INTEGRATOR
    steps_per_contact: float = DEFAULT_STEPS_PER_CONTACT
    # a seed ensemble: every point once per seed (empty: the one ``seed``); a store keeps a
    # record per point and seed, granjax.sweep.columns gives their mean and standard error
    seeds: tuple = ()
    # the square box's side L in cm (the paper's 100); the wall disks keep their spacing, so
    # their number grows with L; n_grains is the caller's (the same fill: n_grains ~ L^2)
    box_side: float = PAPER_BOX
    # a damper's cavity instead of the paper's box: the keyword arguments of
    # granjax.cavity_scene (the cavity, the fill, the grains) as JSON text with sorted keys
    # (:func:`cavity_json`); empty: the paper's box
    cavity: str = ""

    def __post_init__(self):
        for name in ("steps_per_contact", "box_side"):  # 20 and 20.0: one spec
            k = getattr(self, name)
            if isinstance(k, (int, np.integer)) and not isinstance(k, bool):
                object.__setattr__(self, name, float(k))
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))

    def seed_list(self) -> tuple:
        """The seeds every point runs with (``seeds``, else the one ``seed``)."""
        return self.seeds or (int(self.seed),)

    def members(self):
        """(frequency, velocity, chain, rung, seed) per record, in store order: every point of
        the first seed, then of the next; a slow chain per frequency and seed."""
        base = self.points()
        n_chains = len(self.frequencies) if self.protocol == "slow" else 0
        return [(f, v, c + j * n_chains if c >= 0 else -1, k, s)
                for j, s in enumerate(self.seed_list()) for f, v, c, k in base]

    def points(self):
        """(frequency, velocity, chain index, rung) per point, in store order."""
        if self.protocol == "fast":
            return [(f, v, -1, -1) for f, v in zip(self.frequencies, self.velocities)]
        ladder = sorted(self.velocities, reverse=True)
        return [(f, v, c, k) for c, f in enumerate(self.frequencies) for k, v in enumerate(ladder)]

    def to_json(self) -> str:
        d = dataclasses.asdict(self)
        # the fields added later are left out at their defaults: stores written before they
        # existed (all at the defaults) then compare equal and can be resumed
        for k in _LATER_DEFAULTS:
            if d[k] == _LATER_DEFAULTS[k]:
                del d[k]
        if not d["seeds"]:  # likewise the stores written before seed ensembles
            del d["seeds"]
        return json.dumps(d, sort_keys=True)

    def cavity_options(self) -> dict:
        """The keyword arguments of :func:`granjax.cavity_scene` of a cavity's sweep ({} for
        the paper's box)."""
        return json.loads(self.cavity) if self.cavity else {}

    def scene_options(self) -> dict:
        """The keyword arguments of :func:`granjax.build.paper_scene` (or, with a cavity, the
        make_scene options of :func:`granjax.cavity_scene`) this spec sets."""
        kw = {} if self.variant == DEFAULT_VARIANT else {"variant": self.variant}
        kw.update(integrator=self.integrator, steps_per_contact=float(self.steps_per_contact))
        if self.box_side != _LATER_DEFAULTS["box_side"]:
            kw["box_side"] = float(self.box_side)
        return kw


_LATER_DEFAULTS = {f.name: f.default for f in dataclasses.fields(SweepSpec)
                   if f.name in ("integrator", "steps_per_contact", "box_side", "cavity")}


def cavity_json(options: dict) -> str:
    """The ``cavity`` of a spec: cavity_scene's options (those given: no None) as JSON text
    with sorted keys, tuples as lists, so that one cavity has one spelling."""
    given = {k: list(v) if isinstance(v, tuple) else v for k, v in options.items() if v is not None}
    return json.dumps(given, sort_keys=True)


def grid_spec(frequencies: Sequence[float], velocities: Sequence[float], **kw) -> SweepSpec:
    """Every frequency with every velocity (fast) or a ladder per frequency (slow).

    Args:
      frequencies, velocities: Hz; A omega, cm/s (slow: the ladder's rungs).
      kw: further :class:`SweepSpec` fields (``protocol``: "fast" or "slow").

    Returns:
      the :class:`SweepSpec`.
    """
    frequencies = [float(f) for f in frequencies]
    velocities = [float(v) for v in velocities]
    protocol = kw.get("protocol", "fast")
    if protocol == "fast":
        pts = [(f, v) for f in frequencies for v in velocities]
        return SweepSpec(tuple(p[0] for p in pts), tuple(p[1] for p in pts), **kw)
    return SweepSpec(tuple(frequencies), tuple(velocities), **kw)


def scaled_grid(amplitudes: Sequence[float], frequencies: Sequence[float], *, box_side=PAPER_BOX,
                g=GRAVITY, max_velocity: Optional[float] = None, **kw) -> SweepSpec:
    """A grid in the paper's scaled units: A / L and omega / sqrt(g / L) (note [10]).

    Args:
      amplitudes, frequencies: A / L and omega / sqrt(g / L), dimensionless.
      box_side, g: L (cm) and gravity (cm/s^2).
      max_velocity: (cm/s) drops the grid points with A omega above it (the paper's drives
        reach 2000 cm/s; a rectangular grid in A/L and omega reaches far beyond).
      kw: further :class:`SweepSpec` fields (fast cooling only).

    Returns:
      the :class:`SweepSpec` (no point left, or slow cooling: SceneError).
    """
    pts = []
    for w in frequencies:
        omega = float(w) * math.sqrt(g / box_side)
        for a in amplitudes:
            v = float(a) * box_side * omega
            if max_velocity is None or v <= max_velocity * (1 + 1e-9):
                pts.append((omega / (2 * math.pi), v))
    if not pts:
        raise SceneError(f"no grid point has A omega <= {max_velocity} cm/s")
    if kw.get("protocol", "fast") != "fast":
        raise SceneError("a scaled grid is a fast-cooling sweep (slow cooling needs a velocity ladder)")
    return SweepSpec(tuple(p[0] for p in pts), tuple(p[1] for p in pts), box_side=float(box_side), **kw)


def check_spec(spec: SweepSpec):
    if spec.protocol not in ("fast", "slow"):
        raise SceneError(f"protocol must be fast or slow, got {spec.protocol!r}")
    if not spec.frequencies or not spec.velocities:
        raise SceneError("a sweep needs at least one frequency and one velocity")
    if any(not (f > 0 and math.isfinite(f)) for f in spec.frequencies):
        raise SceneError("frequencies must be positive numbers (Hz)")
    if any(not (v > 0 and math.isfinite(v)) for v in spec.velocities):
        raise SceneError("velocities must be positive numbers (cm/s)")
    if spec.discard < 0 or spec.average < 1:
        raise SceneError("need --discard >= 0 and --average >= 1 whole cycles")
    if spec.n_grains < 1:
        raise SceneError("need at least one grain")
    if any(not 0 <= s < 2**32 for s in spec.seeds) or len(set(spec.seeds)) != len(spec.seeds):
        raise SceneError(f"seeds must be distinct whole numbers in 0..{2**32 - 1}, got {list(spec.seeds)}")
    if spec.variant not in VARIANT_NAMES:
        raise SceneError(f"variant must be one of {', '.join(VARIANT_NAMES)}, got {spec.variant!r}")
    if spec.integrator not in INTEGRATORS:
        raise SceneError(f"integrator must be one of {', '.join(INTEGRATORS)}, got {spec.integrator!r}")
    k = spec.steps_per_contact
    if not (isinstance(k, (int, float)) and math.isfinite(k) and k > 0):
        raise SceneError(f"steps per contact must be a positive number, got {k!r}")
    if not (isinstance(spec.box_side, float) and math.isfinite(spec.box_side) and spec.box_side > 0):
        raise SceneError(f"the box side must be a positive number of cm, got {spec.box_side!r}")
    if spec.cavity:
        _check_cavity(spec)


def _check_cavity(spec: SweepSpec):
    """A cavity's sweep: fast cooling of the literal model, its options a JSON object."""
    try:
        options = spec.cavity_options()
    except ValueError:
        options = None
    if not isinstance(options, dict):
        raise SceneError(f"a sweep's cavity must be cavity_scene's options as a JSON object, got {spec.cavity!r}")
    if spec.protocol != "fast":
        raise SceneError("a cavity's sweep is fast cooling (every point from its seeded start): slow cooling "
                         "runs the paper's box", field="protocol")
    if spec.variant != DEFAULT_VARIANT or spec.box_side != PAPER_BOX:
        raise SceneError("variant and box_side are the paper's box's: a cavity's sweep takes its size from its "
                         "cavity", field="variant" if spec.variant != DEFAULT_VARIANT else "box_side")
