"""granjax: a differentiable, vmap-batched 2D soft-disk DEM of vibrated granular matter.

Units are CGS (cm, g, s) throughout. The model is eqs. (1)-(3) of C. Saluena,
T. Poeschel and S. E. Esipov, Phys. Rev. E 59, 4422 (1999).

Importing granjax changes no JAX setting. float64 scenes (and float64 accumulators for
float32 scenes) need JAX's 64-bit types: ``jax.config.update("jax_enable_x64", True)``
before making arrays. The ``granjax`` command and the experiment scripts switch them on.

Importing granjax imports no JAX: the names below load their modules when first used (PEP 562),
so that the JAX-free modules (granjax.constants, granjax.errors, granjax.files,
granjax.materials, granjax.fill, granjax.checks, granjax.ensemble) and the command line's
checks of its input start without JAX.
"""
from __future__ import annotations

import importlib

from .constants import __version__  # noqa: F401

# public name -> (module, name in it). granjax.collide, granjax.sensitivity, granjax.calibrate
# and granjax.design stay the modules they name: their functions are exported as collide_pair,
# damping_sensitivity, calibrate_material and design_damper.
_EXPORTS = {
    "Config": ("scene", "Config"), "Params": ("scene", "Params"), "Scene": ("scene", "Scene"),
    "SceneError": ("scene", "SceneError"),
    "Container": ("build", "Container"), "Drive": ("build", "Drive"), "Material": ("build",
    "Material"), "Numerics": ("build", "Numerics"), "Parts": ("build", "Parts"), "make_scene":
    ("build", "make_scene"), "paper_scene": ("build", "paper_scene"), "time_step_rule":
    ("build", "time_step_rule"),
    "Ledger": ("simulate", "Ledger"), "SimulationError": ("simulate", "SimulationError"),
    "State": ("simulate", "State"), "energies": ("simulate", "energies"), "init_state":
    ("simulate", "init_state"), "observe": ("simulate", "observe"), "rollout": ("simulate",
    "rollout"), "step": ("simulate", "step"),
    "BatchResult": ("engine", "BatchResult"), "MemberFailure": ("engine", "MemberFailure"),
    "Record": ("engine", "Record"), "RunResult": ("engine", "RunResult"), "run": ("engine", "run"),
    "run_scenes": ("engine", "run_scenes"),
    "collide_pair": ("collide", "collide"),
    "damping": ("observables", "damping"), "gamma": ("observables", "gamma"), "run_summary":
    ("observables", "run_summary"), "scaled_units": ("observables", "scaled_units"),
    "velocity_field": ("observables", "velocity_field"),
    "fast_cooling": ("protocols", "fast_cooling"), "slow_cooling": ("protocols",
    "slow_cooling"), "slow_cooling_amplitudes": ("protocols", "slow_cooling_amplitudes"),
    "lyapunov_growth": ("sensitivity", "lyapunov_growth"), "window_damping": ("sensitivity",
    "window_damping"), "damping_sensitivity": ("sensitivity", "sensitivity"),
    "calibrate_material": ("calibrate", "calibrate"),
    "design_damper": ("design", "design"),
    "Ensemble": ("ensemble", "Ensemble"), "LoopOptions": ("optimise", "LoopOptions"),
    "MATERIALS": ("materials", "MATERIALS"), "GrainMaterial": ("materials", "GrainMaterial"),
    "material_options": ("materials", "material_options"), "sphere_masses": ("materials",
    "sphere_masses"),
    "grains_for_fill": ("fill", "grains_for_fill"),
    "cavity_scene": ("cavity", "cavity_scene"),
    "ContainerResponse": ("damper", "ContainerResponse"), "container_response": ("damper",
    "container_response"),
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name):
    """A public name's object, or a submodule (``granjax.cavity``), loaded on first use."""
    if name in _EXPORTS:
        module, attr = _EXPORTS[name]
        value = getattr(importlib.import_module(f".{module}", __name__), attr)
    else:
        try:
            value = importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as e:
            if e.name != f"{__name__}.{name}":  # the submodule exists; something it imports does not
                raise
            raise AttributeError(f"module 'granjax' has no attribute {name!r}") from None
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
