"""The pure step, its state, energy accounting and blow-up checks.

The step is a pure function ``step(config, params, state) -> state`` and reads as
the paper's model: contact forces (eqs. 1-3) between grains and with the wall
disks, the flat backstop behind the walls, gravity, and the inertial force of
the shaken container frame; then one integrator update.

Energy accounting is part of the state (:class:`granjax.ledger.Ledger`): the cumulative work
the walls do on the grains in the lab frame (the paper's estimate (i)), the work
of the inertial force in the container frame, and the dissipated work in
contacts (estimate (ii)), split into normal damping and tangential friction,
grain-grain and grain-wall. Rates are integrated with the trapezoidal rule.
The balance  E_lab(t) - E_lab(0) = W_walls - D  holds to O(dt^2).

The forces of one instant are :mod:`granjax.forces`'s; :mod:`granjax.integrators` turns
them into the motion at t + dt.

Faults (NaN, a disk centre nearly inside another disk, a disk outside the
container) are bits in the state; the host driver (:mod:`granjax.engine`) reads
them between jitted chunks and turns them into :class:`SimulationError`.
"""
from __future__ import annotations

from typing import Any, Optional

import jax
import jax.numpy as jnp
from jax import lax

from . import neighbors as nb
from ._pytree import batch_of_one, first_member, pytree_dataclass
from .errors import ADVICE
from .forces import contact_forces, drive, material, row_sums  # noqa: F401  (material: re-exported)
from .integrators import SCHEMES, Kinematics
from .ledger import LEDGER_FIELDS, Ledger  # noqa: F401  (the ledger is the state's)
from .neighbors import Neighbors
from .scene import Config, Params, Scene, wide_dtype
from .walls import container_acceleration, container_position, container_velocity, wall_positions

# Fault bits, set inside the jitted step and read on the host.
FAULT_NONFINITE = 1
FAULT_DEEP_OVERLAP = 2
FAULT_OUTSIDE = 4
_FAULT_TEXT = {
    FAULT_NONFINITE: "a position or velocity became NaN or infinite",
    FAULT_DEEP_OVERLAP: "two disks nearly passed through each other (compression above "
    "Config.fault_overlap of their contact distance)",
    FAULT_OUTSIDE: "a disk centre left the container",
}


def fault_message(code: int) -> str:
    """The reasons behind a fault bit mask, in words.

    Args:
      code: a bit mask of ``FAULT_*`` (:attr:`State.fault_code`).

    Returns:
      the reason of every bit set, joined by "; " ("" for 0).
    """
    return "; ".join(text for bit, text in _FAULT_TEXT.items() if code & bit)


class SimulationError(RuntimeError):
    """A run went unstable. ``state`` is the last good state (end of step ``step - 1``).

    ``advice``: a key of :data:`granjax.errors.ADVICE` (what usually cures it), said after the
    message with where the last good state is; ``reason`` is the message without them."""

    def __init__(self, message, *, step, time, state, fault_code, advice=None):
        self.reason, self.advice = message, advice
        if advice is not None:
            message = f"{message} The last good state (step {step - 1}) is attached as .state; {ADVICE[advice]}."
        super().__init__(message)
        self.step = step
        self.time = time
        self.state = state
        self.fault_code = fault_code


@pytree_dataclass
class State:
    """Dynamic state of one scene. Positions and velocities in the container frame."""

    position: jax.Array  # (N, 2) cm
    velocity: jax.Array  # (N, 2) cm/s
    spin: jax.Array  # (N,) rad/s
    accel: jax.Array  # (N, 2) cm/s^2, acceleration at the last force evaluation
    spin_accel: jax.Array  # (N,) rad/s^2
    extra: Any  # the integrator's own state (granjax.integrators: GearState, or () for Verlet)
    step: jax.Array  # () int32, steps taken; time = step * dt
    nbrs: Neighbors  # the neighbour list
    work: Ledger  # cumulative works
    rates: Ledger  # rates at the last force evaluation (for the trapezoid rule)
    elastic_energy: jax.Array  # () erg, stored in contacts at the last evaluation
    max_overlap: jax.Array  # () largest xi / (R_i + R_j) seen so far
    fault_code: jax.Array  # () int32 bit mask of FAULT_* seen so far
    fault_step: jax.Array  # () int32, first step with a fault, -1 if none

    @property
    def kinematics(self) -> Kinematics:
        """The grains' motion, as the integrators read it."""
        return Kinematics(self.position, self.velocity, self.spin, self.accel, self.spin_accel)


def time_of(state: State, params: Params):
    """The time of a state.

    Args:
      state: a scene's state.
      params: its parameters (dt).

    Returns:
      t = step dt (s), in dt's dtype.
    """
    return state.step.astype(params.dt.dtype) * params.dt


def all_particles(config: Config, params: Params, position):
    """Grain and wall-disk centres stacked, as the neighbour list sees them.

    Args:
      config, params: the scene's.
      position: (N, 2) grain centres, cm.

    Returns:
      (N + n_wall, 2): the grains', then the wall disks' centres (the grains' alone without walls).
    """
    if not config.walls:
        return position
    walls = wall_positions(params.box_side, config.wall_per_side).astype(position.dtype)
    return jnp.concatenate([position, walls], 0)

def grain_sums(config: Config, params: Params, position, velocity):
    """Sums over the grains, in one pass.

    Outside: a centre beyond the box's sides, or above ``Config.headroom`` times its height
    (an open top's room).

    Args:
      config, params: the scene's.
      position, velocity: (N, 2) of the grains, container frame.

    Returns:
      (4,): the momentum P along the drive axis, sum m v^2, the count of disks outside the
      container, and a probe that is finite iff every position and velocity is.
    """
    m = params.mass
    x, y = position[:, 0], position[:, 1]
    vx, vy = velocity[:, 0], velocity[:, 1]
    outside = (x < 0.0) | (x > params.box_side) | (y < 0.0) | (y > config.headroom * params.box_height)
    along = vx * params.drive_axis[0] + vy * params.drive_axis[1]
    return row_sums(jnp.stack([m * along, m * (vx * vx + vy * vy), outside.astype(x.dtype), x + y + vx + vy]))


def _rates(params: Params, t, sums, aux) -> Ledger:
    """Power of walls (lab frame) and inertial force (container frame); dissipation rates;
    sum m v^2 in both frames (its time integral is the denominator of eq. 4); the force of the
    container on the grains along the drive against sin and cos of the drive and alone.
    ``sums``: :func:`grain_sums` of the state."""
    amplitude, omega = drive(params, t.dtype)
    drive_accel = -container_acceleration(t, amplitude, omega)
    u = container_velocity(t, amplitude, omega)
    momentum, mv2 = sums[0], sums[1]
    # lab frame: v + u e_drive, so sum m |v_lab|^2 = sum m v^2 + 2 u P_drive + M u^2
    mv2_lab = mv2 + 2.0 * u * momentum + jnp.sum(params.mass) * u * u
    force = aux["wall_force"][0] * params.drive_axis[0] + aux["wall_force"][1] * params.drive_axis[1]
    return Ledger.of(
        wall_work=force * u,
        inertial_work=drive_accel * momentum,
        normal_gg=aux["normal_gg"],
        tangential_gg=aux["tangential_gg"],
        normal_gw=aux["normal_gw"],
        tangential_gw=aux["tangential_gw"],
        mv2_time=mv2,
        mv2_time_lab=mv2_lab,
        force_sin=force * jnp.sin(omega * t),
        force_cos=force * jnp.cos(omega * t),
        force_impulse=force,
    )


def faults(config: Config, sums, overlap):
    """Fault bits from :func:`grain_sums` and the deepest overlap.

    A NaN or infinity in any position or velocity makes the probe sum non-finite;
    a disk centre outside [0, L]^2 is counted (a NaN one is caught by the probe).

    Args:
      config: the scene's (its fault limit ``fault_overlap``).
      sums: :func:`grain_sums` of the state.
      overlap: the deepest contact, xi / (R_i + R_j).

    Returns:
      () int32 bit mask of ``FAULT_*``.
    """
    code = jnp.where(jnp.isfinite(sums[3]), 0, FAULT_NONFINITE)
    code = code | jnp.where(overlap >= config.fault_overlap, FAULT_DEEP_OVERLAP, 0)
    code = code | jnp.where(sums[2] > 0, FAULT_OUTSIDE, 0)
    return code.astype(jnp.int32)


@pytree_dataclass
class Evaluation:
    """Where one step evaluates its forces: the integrator's predicted motion, and the time."""

    kinematics: Kinematics  # positions, velocities and spins there (accelerations: predicted)
    time: jax.Array  # () s


def evaluation_point(config: Config, params: Params, state: State) -> Evaluation:
    """Phase 1 of a step: the integrator's prediction of where the forces are read.

    Args:
      config, params: the scene's.
      state: the state at the start of the step.

    Returns:
      the :class:`Evaluation`.
    """
    predicted, t_offset = SCHEMES[config.integrator].predict(state.kinematics, state.extra, params.dt)
    return Evaluation(predicted, time_of(state, params) + t_offset * params.dt)


def neighbor_positions(config: Config, params: Params, ev: Evaluation):
    """What the neighbour list must be valid for (no gradient flows through the bookkeeping).

    Args:
      config, params: the scene's.
      ev: the step's :class:`Evaluation`.

    Returns:
      :func:`all_particles` at the evaluation point, gradient stopped.
    """
    return lax.stop_gradient(all_particles(config, params, ev.kinematics.position))


def advance(config: Config, params: Params, state: State, ev: Evaluation, nbrs, prefix=None) -> State:
    """Phase 3 of a step: forces at ``ev``; the integrator's correction; the energy ledger
    (trapezoid rule) and the fault flags.

    Args:
      config, params: the scene's.
      state: the state at the start of the step.
      ev: its :func:`evaluation_point`.
      nbrs: the neighbour list, up to date at ``ev``.
      prefix: the pair-list prefix to use (see :func:`granjax.forces.contact_forces`).

    Returns:
      the state at t + dt.
    """
    dt = params.dt
    at = ev.kinematics
    accel, spin_accel, aux = contact_forces(config, params, at.position, at.velocity, at.spin, ev.time, nbrs,
                                            prefix)
    new, extra = SCHEMES[config.integrator].correct(state.kinematics, state.extra, at, accel, spin_accel, dt)
    sums = grain_sums(config, params, new.position, new.velocity)
    rates = _rates(params, time_of(state, params) + dt, sums, aux)
    half_dt = 0.5 * dt.astype(wide_dtype())
    work = Ledger(state.work.values + half_dt * (state.rates.values + rates.values))
    code = faults(config, sums, aux["overlap"])
    new_fault = (state.fault_code == 0) & (code != 0)
    return State(
        **new._asdict(),  # position, velocity, spin, accel, spin_accel
        extra=extra,
        step=state.step + 1,
        nbrs=nbrs,
        work=work,
        rates=rates,
        elastic_energy=aux["elastic"],
        max_overlap=jnp.maximum(state.max_overlap, aux["overlap"]),
        fault_code=state.fault_code | code,
        fault_step=jnp.where(new_fault, state.step + 1, state.fault_step),
    )


def step(config: Config, params: Params, state: State) -> State:
    """Advance one time step (pure; jit, vmap and grad apply).

    Three phases: the integrator predicts where the forces are evaluated; the
    neighbour list is brought up to date there (``lax.cond`` rebuilds); forces,
    correction, ledger. A batch (:mod:`granjax.batch`) runs the same phases with
    one rebuild decision for the whole batch in the middle.

    Args:
      config, params: the scene's.
      state: the state at t.

    Returns:
      the state at t + dt.
    """
    ev = evaluation_point(config, params, state)
    nbrs = nb.update_one(config, lax.stop_gradient(params), state.nbrs, neighbor_positions(config, params, ev))
    return advance(config, params, state, ev, nbrs)


def initial_state(config: Config, params: Params, position, velocity, spin, nbrs) -> State:
    """The state at t = 0 from disks and an allocated neighbour structure (pure; vmappable).

    Args:
      config, params: the scene's.
      position, velocity: (N, 2) of the grains, cm and cm/s, container frame.
      spin: (N,) rad/s.
      nbrs: a :class:`granjax.neighbors.Neighbors` allocated for these positions.

    Returns:
      the :class:`State`, its forces evaluated at t = 0 and its ledger at zero.
    """
    t0 = jnp.zeros((), position.dtype)
    accel, spin_accel, aux = contact_forces(config, params, position, velocity, spin, t0, nbrs)
    return State(
        position=position,
        velocity=velocity,
        spin=spin,
        accel=accel,
        spin_accel=spin_accel,
        extra=SCHEMES[config.integrator].init(Kinematics(position, velocity, spin, accel, spin_accel)),
        step=jnp.zeros((), jnp.int32),
        nbrs=nbrs,
        work=Ledger.zeros(),
        rates=_rates(params, t0, grain_sums(config, params, position, velocity), aux),
        elastic_energy=aux["elastic"],
        max_overlap=jnp.asarray(aux["overlap"], position.dtype),
        fault_code=jnp.zeros((), jnp.int32),
        fault_step=jnp.full((), -1, jnp.int32),
    )


def init_state(scene: Scene, *, pair_capacity: Optional[int] = None) -> State:
    """The scene's initial state: neighbour list allocated, forces evaluated at t = 0.

    Args:
      scene: a :class:`granjax.Scene` (:func:`granjax.make_scene`, :func:`granjax.paper_scene`).
      pair_capacity: slots of the pair list (default: what the start needs, with room).

    Returns:
      the :class:`State` at t = 0, in the scene's dtype.
    """
    config, params = scene.config, scene.params
    f = config.jnp_dtype
    position = jnp.asarray(scene.position, f)
    velocity = jnp.asarray(scene.velocity, f)
    spin = jnp.asarray(scene.spin, f)
    nbrs_b = nb.allocate(config, batch_of_one(params), all_particles(config, params, position)[None],
                         pair_capacity=pair_capacity)
    nbrs = first_member(nbrs_b)
    return initial_state(config, params, position, velocity, spin, nbrs)


# --- energies -----------------------------------------------------------------


def energies(config: Config, params: Params, state: State) -> dict:
    """Energies (erg) of a state. Kinetic energy in both frames.

    Args:
      config, params: the scene's.
      state: the state.

    Returns:
      a dict of () arrays: ``kinetic_lab``, ``kinetic`` (container frame), ``rotational``,
      ``potential`` (lab-frame heights; 0 without gravity), ``elastic``, ``total_lab``, ``total``.
    """
    t = time_of(state, params)
    m = params.mass
    v = state.velocity
    ke_cf = 0.5 * jnp.sum(m * jnp.sum(v * v, -1))
    amplitude, omega = drive(params, t.dtype)
    u = container_velocity(t, amplitude, omega)
    v_lab = v + u * params.drive_axis
    ke_lab = 0.5 * jnp.sum(m * jnp.sum(v_lab * v_lab, -1))
    rot = 0.5 * jnp.sum(params.inertia * state.spin**2)
    # heights in the lab frame: a vertical drive lifts the grains with the container
    lift = container_position(t, amplitude, omega) * params.drive_axis[1]
    pot = jnp.sum(m * params.g * (state.position[:, 1] + lift)) if config.gravity else jnp.zeros_like(ke_cf)
    return dict(
        kinetic_lab=ke_lab,
        kinetic=ke_cf,
        rotational=rot,
        potential=pot,
        elastic=state.elastic_energy,
        total_lab=ke_lab + rot + pot + state.elastic_energy,
        total=ke_cf + rot + pot + state.elastic_energy,
    )


def observe(config: Config, params: Params, state: State) -> dict:
    """One row of the time series: time, energies (float64) and cumulative works.

    Args:
      config, params: the scene's.
      state: the state.

    Returns:
      a dict of () float64 arrays: :func:`energies`, ``time``, ``sum_mv2``, the ledger's
      fields (:data:`granjax.ledger.LEDGER_FIELDS`) and ``max_overlap``.
    """
    wide = wide_dtype()
    row = {k: v.astype(wide) for k, v in energies(config, params, state).items()}
    row["time"] = time_of(state, params).astype(wide)
    row["sum_mv2"] = jnp.sum(params.mass * jnp.sum(state.velocity**2, -1)).astype(wide)
    for name in LEDGER_FIELDS:
        row[name] = getattr(state.work, name)
    row["max_overlap"] = state.max_overlap.astype(wide)
    return row


# --- rollouts -------------------------------------------------------------------


def rollout(config: Config, params: Params, state: State, n_steps: int) -> State:
    """``n_steps`` steps in one ``lax.scan`` (pure; use under jit/grad/vmap).

    Args:
      config, params: the scene's.
      state: the state to start from.
      n_steps: how many steps (a Python int).

    Returns:
      the state after ``n_steps`` steps.
    """

    def body(s, _):
        return step(config, params, s), None

    return lax.scan(body, state, None, length=n_steps)[0]
