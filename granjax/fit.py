"""Fits of the paper's damping laws, eqs. (6) and (7), by gradient (optax) in log space.

The two branches of Fig. 3(a) (CGS units: A omega in cm/s, b in 1/s):

- gas, eq. (6):     b = C_g (A omega) / L          for A omega >~ sqrt(L g)
- liquid, eq. (7):  b = C_l g / (A omega)          for sqrt(R g) <~ A omega <~ sqrt(L g), Gamma >~ 1

and the paper's solid line, their sum b = C_l g / (A omega) + C_g (A omega) / L, whose minimum
lies at (A omega)_G = sqrt(C_l g L / C_g) (d b / d(A omega) = 0) with b_min = 2 sqrt(C_l C_g g / L).
The paper's values C_g = 0.1, C_l = 0.45 put it at 2.12 sqrt(L g) = 664 cm/s for L = 100 cm.

Each prefactor is fitted on its own branch by minimising the mean squared error of log b
against the log of the law, with Adam (optax) on log C. Bootstrap uncertainties resample the
points of each branch with replacement (as multinomial counts, so every resample has the
same shapes and the fits of all resamples run as one ``jax.vmap``).

Branch rule (:func:`branch_rule`, every bound can be overridden):

- gas:     A omega > gas_min = sqrt(L g)
- liquid:  liquid_min < A omega <= liquid_max, with liquid_min = sqrt(R g) (R = 1 cm, the mean
  grain radius), liquid_max = sqrt(L g), and Gamma > gamma_min = 1 when Gamma is given.

Points in neither branch (the solid and glassy regimes) are left out of the fits.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .scene import GRAVITY  # 981 cm/s^2
from .scene import PAPER_BOX as BOX_SIDE  # cm, the paper's L

GRAIN_RADIUS = 1.0  # cm, R in the liquid branch's lower bound sqrt(R g)
PAPER_C_G = 0.1
PAPER_C_L = 0.45

# Adam on log C: the loss is a quadratic bowl of curvature 2 in log C for one branch, so a
# learning rate decaying from 0.1 converges from C = 1 to machine-level accuracy in 3000 steps.
FIT_STEPS = 3000
LEARNING_RATE = 0.1
FINAL_LEARNING_RATE = 1e-4
GRADIENT_TOLERANCE = 1e-6


class FitError(ValueError):
    """The data cannot be fitted (no points, non-positive values, no convergence)."""


# --- the laws ---------------------------------------------------------------------------


def gas_law(velocity, C_g, L=BOX_SIDE):
    """Eq. (6): b = C_g (A omega) / L (1/s).

    Args:
      velocity, C_g, L: A omega (cm/s, float or array); the prefactor; the box side (cm).

    Returns:
      b, 1/s.
    """
    return C_g * velocity / L


def liquid_law(velocity, C_l, g=GRAVITY):
    """Eq. (7): b = C_l g / (A omega) (1/s).

    Args:
      velocity, C_l, g: A omega (cm/s, float or array); the prefactor; gravity (cm/s^2).

    Returns:
      b, 1/s.
    """
    return C_l * g / velocity


def combined_law(velocity, C_g, C_l, L=BOX_SIDE, g=GRAVITY):
    """The paper's solid line in Fig. 3(a): b = C_l g / (A omega) + C_g (A omega) / L.

    Args:
      velocity, C_g, C_l: A omega (cm/s, float or array); the prefactors.
      L, g: the box side (cm) and gravity (cm/s^2).

    Returns:
      b, 1/s.
    """
    return liquid_law(velocity, C_l, g) + gas_law(velocity, C_g, L)


def minimum_velocity(C_g, C_l, L=BOX_SIDE, g=GRAVITY):
    """(A omega)_G = sqrt(C_l g L / C_g): where the combined law has its minimum (cm/s).

    Args:
      C_g, C_l, L, g: the prefactors; the box side (cm) and gravity (cm/s^2).

    Returns:
      (A omega)_G, cm/s.
    """
    return math.sqrt(C_l * g * L / C_g)


def minimum_damping(C_g, C_l, L=BOX_SIDE, g=GRAVITY):
    """The combined law at its minimum: b_min = 2 sqrt(C_l C_g g / L) (1/s).

    Args:
      C_g, C_l, L, g: the prefactors; the box side (cm) and gravity (cm/s^2).

    Returns:
      b_min, 1/s.
    """
    return 2.0 * math.sqrt(C_l * C_g * g / L)


# --- which point belongs to which branch ----------------------------------------------------


@dataclasses.dataclass(frozen=True)
class BranchRule:
    """Velocity (cm/s) and Gamma bounds of the two branches; see the module docstring."""

    gas_min: float
    liquid_min: float
    liquid_max: float
    gamma_min: float = 1.0

    def split(self, velocity, gamma=None):
        """Boolean masks (gas, liquid) over the points."""
        v = np.asarray(velocity, np.float64)
        gas = v > self.gas_min
        liquid = (v > self.liquid_min) & (v <= self.liquid_max)
        if gamma is not None:
            liquid &= np.asarray(gamma, np.float64) > self.gamma_min
        return gas, liquid


def branch_rule(L=BOX_SIDE, g=GRAVITY, *, gas_min=None, liquid_max=None, liquid_min=None,
                grain_radius=GRAIN_RADIUS, gamma_min=1.0) -> BranchRule:
    """The default split, sqrt(L g) between the branches and sqrt(R g) below the liquid.

    Args:
      L, g: the box side (cm) and gravity (cm/s^2).
      gas_min, liquid_max, liquid_min: the branches' A omega bounds, cm/s (None: the default).
      grain_radius: R, cm.
      gamma_min: the liquid branch's points have Gamma above it.

    Returns:
      the :class:`BranchRule` (an empty liquid branch: FitError).
    """
    rule = BranchRule(
        gas_min=math.sqrt(L * g) if gas_min is None else float(gas_min),
        liquid_min=math.sqrt(grain_radius * g) if liquid_min is None else float(liquid_min),
        liquid_max=math.sqrt(L * g) if liquid_max is None else float(liquid_max),
        gamma_min=float(gamma_min),
    )
    if not rule.liquid_min < rule.liquid_max:
        raise FitError(f"liquid branch is empty: liquid_min = {rule.liquid_min} >= liquid_max = {rule.liquid_max}")
    return rule


# --- the gradient fit -----------------------------------------------------------------------


def _log_gas(theta, log_v, L, g):
    return theta[0] + log_v - jnp.log(L)


def _log_liquid(theta, log_v, L, g):
    return theta[0] + jnp.log(g) - log_v


def _log_combined(theta, log_v, L, g):
    # theta = (log C_g, log C_l); log of the sum, written with logaddexp for stability
    return jnp.logaddexp(theta[0] + log_v - jnp.log(L), theta[1] + jnp.log(g) - log_v)


def _adam_fit(log_model: Callable, theta0, log_v, log_b, weights, L, g, steps=FIT_STEPS):
    """Minimise sum_i w_i (log b_i - log_model(theta, v_i))^2 / sum_i w_i with Adam.

    Returns (theta, loss, gradient norm) at the end. ``weights`` are bootstrap counts
    (all ones for the fit itself). Pure; vmap over ``weights`` fits many resamples at once.
    """

    def loss_fn(theta):
        r = log_b - log_model(theta, log_v, L, g)
        return jnp.sum(weights * r * r) / jnp.sum(weights)

    schedule = optax.exponential_decay(LEARNING_RATE, transition_steps=steps,
                                       decay_rate=FINAL_LEARNING_RATE / LEARNING_RATE)
    opt = optax.adam(schedule)
    grad_fn = jax.value_and_grad(loss_fn)

    def body(carry, _):
        theta, opt_state = carry
        _, grad = grad_fn(theta)
        updates, opt_state = opt.update(grad, opt_state, theta)
        return (optax.apply_updates(theta, updates), opt_state), None

    (theta, _), _ = jax.lax.scan(body, (theta0, opt.init(theta0)), None, length=steps)
    loss, grad = grad_fn(theta)
    return theta, loss, jnp.sqrt(jnp.sum(grad * grad))


_LAWS = {"gas": (_log_gas, 1), "liquid": (_log_liquid, 1), "combined": (_log_combined, 2)}


@functools.partial(jax.jit, static_argnames=("law",))
def _fit_batch(law, log_v, log_b, weights, L, g):
    """Fit ``law`` once per row of ``weights`` (vmapped), each from C = 1."""
    log_model, k = _LAWS[law]
    return jax.vmap(lambda w: _adam_fit(log_model, jnp.zeros(k), log_v, log_b, w, L, g))(weights)


def _check_points(velocity, damping):
    v = np.asarray(velocity, np.float64).reshape(-1)
    b = np.asarray(damping, np.float64).reshape(-1)
    if v.shape != b.shape:
        raise FitError(f"velocity and damping need the same length, got {v.size} and {b.size}")
    bad = ~(np.isfinite(v) & np.isfinite(b) & (v > 0) & (b > 0))
    if np.any(bad):
        i = int(np.argmax(bad))
        raise FitError(f"log-space fits need finite positive A omega and b: point {i} has "
                       f"A omega = {v[i]}, b = {b[i]} ({int(bad.sum())} such points)")
    return v, b


def _bootstrap_weights(n, n_boot, seed):
    """Row 0: the data itself (all ones); rows 1..n_boot: multinomial resampling counts."""
    rng = np.random.default_rng(seed)
    counts = rng.multinomial(n, np.full(n, 1.0 / n), size=n_boot).astype(np.float64)
    return np.concatenate([np.ones((1, n)), counts])


def fit_law(law: str, velocity, damping, *, L=BOX_SIDE, g=GRAVITY, n_boot=200, seed=0) -> dict:
    """Fit one law ("gas", "liquid" or "combined") to points (A omega, b) in log space.

    Args:
      law: "gas", "liquid" or "combined".
      velocity, damping: per point A omega (cm/s) and b (1/s).
      L, g: the box side (cm) and gravity (cm/s^2).
      n_boot, seed: the bootstrap resamples and their seed.

    Returns:
      dict with ``params`` (C_g, or C_l, or (C_g, C_l) for "combined"), ``loss`` (mean
      squared log residual), ``boot`` ((n_boot, k) fitted prefactors of the resamples) and
      ``err`` (their standard deviation).

    Raises:
      FitError: when there are no points, when a value is not positive, or when Adam has not
        converged.
    """
    if law not in _LAWS:
        raise FitError(f"law must be one of {sorted(_LAWS)}, got {law!r}")
    v, b = _check_points(velocity, damping)
    k = _LAWS[law][1]
    if v.size < k:
        raise FitError(f"the {law} law has {k} parameter(s) and needs at least {k} point(s), got {v.size}")
    weights = _bootstrap_weights(v.size, int(n_boot), seed)
    theta, loss, grad_norm = _fit_batch(law, jnp.log(v), jnp.log(b), jnp.asarray(weights), float(L), float(g))
    theta, loss, grad_norm = np.asarray(theta), np.asarray(loss), np.asarray(grad_norm)
    if not (np.isfinite(grad_norm[0]) and grad_norm[0] < GRADIENT_TOLERANCE):
        raise FitError(f"the {law} fit did not converge: |grad| = {grad_norm[0]:.3g} after {FIT_STEPS} Adam steps")
    boot = np.exp(theta[1:])
    return {
        "params": np.exp(theta[0]),
        "loss": float(loss[0]),
        "boot": boot,
        "err": boot.std(axis=0, ddof=1) if len(boot) > 1 else np.full(k, np.nan),
        "n_points": int(v.size),
    }


def fit_laws(velocity, damping, *, gamma=None, L=BOX_SIDE, g=GRAVITY, gas_min=None, liquid_max=None,
             liquid_min=None, gamma_min=1.0, n_boot=200, seed=0, joint=True) -> dict:
    """Fit C_g on the gas branch and C_l on the liquid branch; the minimum of their sum.

    A branch without points gives NaN for its prefactor (and the minimum); the counts say why.

    Args:
      velocity, damping: per point A omega (cm/s) and b (1/s).
      gamma: per point Gamma = A omega^2 / g; when given, Gamma <= ``gamma_min`` keeps a point out of the liquid.
      L, g: the box side (cm) and gravity (cm/s^2).
      gas_min, liquid_max, liquid_min, gamma_min: the branch bounds (cm/s), default :func:`branch_rule`'s.
      n_boot, seed: bootstrap resamples (each branch resampled with replacement) and their seed.
      joint: also fit the combined law to both branches at once.

    Returns:
      - ``C_g``, ``C_l``, ``minimum_velocity`` = sqrt(C_l g L / C_g) (cm/s), ``minimum_damping``;
      - ``C_g_err``, ``C_l_err``, ``minimum_velocity_err``: standard deviations over the resamples;
      - ``n_gas``, ``n_liquid``, ``gas``, ``liquid`` (boolean masks), ``rule`` (the bounds),
        ``loss_gas``, ``loss_liquid``;
      - with ``joint``, ``joint``: the combined law fitted to the points of both branches at once
        (C_g, C_l, minimum_velocity; NaN and an ``error`` message when that fit does not converge,
        as on data with no minimum). Near the crossover both terms matter, so on data that follow
        the sum the branch-by-branch fits are biased high and the joint fit is the unbiased one.
    """
    v, b = _check_points(velocity, damping)
    if gamma is not None and np.shape(gamma) != v.shape:
        raise FitError(f"gamma needs one value per point ({v.size}), got shape {np.shape(gamma)}")
    rule = branch_rule(L, g, gas_min=gas_min, liquid_max=liquid_max, liquid_min=liquid_min, gamma_min=gamma_min)
    gas, liquid = rule.split(v, gamma)
    out = {"n_gas": int(gas.sum()), "n_liquid": int(liquid.sum()), "gas": gas, "liquid": liquid,
           "rule": dataclasses.asdict(rule), "L": float(L), "g": float(g), "n_boot": int(n_boot), "seed": seed}
    boots = {}
    for name, law, mask, s in (("C_g", "gas", gas, seed), ("C_l", "liquid", liquid, seed + 1)):
        if mask.any():
            r = fit_law(law, v[mask], b[mask], L=L, g=g, n_boot=n_boot, seed=s)
            out[name], out[name + "_err"], out["loss_" + law] = float(r["params"][0]), float(r["err"][0]), r["loss"]
            boots[name] = r["boot"][:, 0]
        else:
            out[name], out[name + "_err"], out["loss_" + law] = math.nan, math.nan, math.nan
    if boots.keys() == {"C_g", "C_l"}:
        out["minimum_velocity"] = minimum_velocity(out["C_g"], out["C_l"], L, g)
        out["minimum_damping"] = minimum_damping(out["C_g"], out["C_l"], L, g)
        vmin = np.sqrt(boots["C_l"] * g * L / boots["C_g"])
        out["minimum_velocity_err"] = float(vmin.std(ddof=1)) if vmin.size > 1 else math.nan
    else:
        out["minimum_velocity"] = out["minimum_damping"] = out["minimum_velocity_err"] = math.nan
    if joint:
        both = gas | liquid
        out["joint"] = {"C_g": math.nan, "C_l": math.nan, "minimum_velocity": math.nan}
        if out["n_gas"] and out["n_liquid"]:
            try:
                r = fit_law("combined", v[both], b[both], L=L, g=g, n_boot=0, seed=seed)
            except FitError as e:  # e.g. data without a minimum: C_g or C_l runs off to 0
                out["joint"]["error"] = str(e)
            else:
                c_g, c_l = (float(c) for c in r["params"])
                out["joint"] = {"C_g": c_g, "C_l": c_l, "minimum_velocity": minimum_velocity(c_g, c_l, L, g),
                                "loss": r["loss"]}
    return out


ONSET_THRESHOLD = 0.5  # V / A omega of "a rapid convective regime" (see critical_velocity)


def critical_velocity(velocity, collective_velocity, *, threshold=ONSET_THRESHOLD) -> Optional[float]:
    """Onset of convection (Fig. 2): where V falls below threshold * A omega, coming down
    from the rolls.

    The paper: "below (A omega)_cr there is slow collective motion in the system, but close
    to this point there is a transition into a rapid convective regime". Points are sorted
    by A omega; from the point of largest V / A omega (the rolls) the rule walks down in
    A omega while V >= threshold * A omega; the onset is the last point it reaches. It counts
    only when bracketed, i.e. the next smaller A omega has V below the threshold (otherwise
    the jump lies below the grid and None is returned; None also when V never reaches it).
    Walking down from the rolls, not up from the bottom, keeps a single noisy point of the
    slow side from being taken for the onset. NaN values of V are ignored.

    The default 0.5 reads "rapid" as a flow speed comparable to the drive's: measured at 20,
    40, 80 Hz (slow cooling, 30 + 30 cycles, steady), V / A omega is 0.1-0.45 on the slow
    side and 0.6-1.5 past the jump, so 0.1 (the first default) lay under the slow motion and
    never bracketed the onset.

    Args:
      velocity, collective_velocity: per point A omega and V, cm/s.
      threshold: V / A omega at the onset.

    Returns:
      the onset (A omega)_cr, cm/s, or None.
    """
    v = np.asarray(velocity, np.float64).reshape(-1)
    V = np.asarray(collective_velocity, np.float64).reshape(-1)
    keep = np.isfinite(v) & np.isfinite(V) & (v > 0)
    v, V = v[keep], V[keep]
    if len(v) == 0:
        return None
    order = np.argsort(v)
    v, V = v[order], V[order]
    ratio = V / v
    k = int(np.argmax(ratio))
    if ratio[k] < threshold:
        return None
    while k > 0 and ratio[k - 1] >= threshold:
        k -= 1
    return float(v[k]) if k > 0 else None
