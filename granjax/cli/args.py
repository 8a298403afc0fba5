"""The command line's argparse types, JAX-free: the figure scripts (experiments/) parse their
options with them too.

This module imports only the standard library and :mod:`granjax.cli.limits` at the top; the
one library function it calls (:func:`granjax.schedule.usable_cores`, itself JAX-free) is
imported where it is used. ``tests/test_layout.py`` loads it by file path, without the
``granjax`` package (whose ``__init__`` imports JAX), and checks that JAX stays unloaded.
"""
from __future__ import annotations

import argparse
import math
import os
import re

from .limits import DEFAULT_MAX_HOURS, MAX_BATCH, MAX_CYCLES, MAX_POINTS, MAX_SEED, MAX_SEED_COUNT


def number(what, *, lo=None, hi=None, lo_open=False, integer=False):
    """An argparse type: a finite number (``integer``: a whole one) in [lo, hi] ((lo, hi] with
    ``lo_open``). ``what`` names it in messages ("frequency in Hz")."""

    def parse(text):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'a whole number' if integer else 'a number'} "
                                             f"({what}), got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite number ({what}), got {text!r}")
        if lo is not None and (value <= lo if lo_open else value < lo):
            if lo_open:
                rule = "must be positive" if lo == 0 else f"must be above {lo:g}"
            else:
                rule = "must not be negative" if lo == 0 else f"must be at least {lo:g}"
            raise argparse.ArgumentTypeError(f"{rule}, got {text}")
        if hi is not None and value > hi:
            raise argparse.ArgumentTypeError(f"must be at most {hi:.12g}, got {text}")
        return value

    return parse


def _items(text):
    parts = text.split(",")
    if any(not p.strip() for p in parts):
        raise argparse.ArgumentTypeError(f"empty item in {text!r} (comma-separated numbers, no empty ones)")
    if len(parts) > MAX_POINTS:
        raise argparse.ArgumentTypeError(f"{len(parts)} items, at most {MAX_POINTS}")
    return parts


def float_list(what, hi):
    def parse(text):
        try:
            values = [float(x) for x in _items(text)]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated numbers ({what}), got {text!r}") from None
        if not all(math.isfinite(v) and v > 0 for v in values):
            raise argparse.ArgumentTypeError(f"expected positive finite numbers ({what}), got {text!r}")
        if max(values) > hi:
            raise argparse.ArgumentTypeError(f"{what} must be at most {hi:g}, got {max(values):g}")
        return values

    return parse


def int_list(text):
    values = float_list("batch sizes", MAX_BATCH)(text)
    if not all(v == int(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected whole numbers, got {text!r}")
    return [int(v) for v in values]


def grid(text):
    try:
        parts = [p.split(":") for p in text.split(",")]
        (a_lo, a_hi, na), (w_lo, w_hi, nw) = parts
        out = (float(a_lo), float(a_hi), int(na), float(w_lo), float(w_hi), int(nw))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected A_LO:A_HI:NA,W_LO:W_HI:NW, got {text!r}") from None
    if not all(math.isfinite(x) for x in out):
        raise argparse.ArgumentTypeError(f"expected finite numbers, got {text!r}")
    if not (0 < out[0] <= out[1] and out[2] >= 1 and 0 < out[3] <= out[4] and out[5] >= 1):
        raise argparse.ArgumentTypeError(f"expected 0 < LO <= HI and counts >= 1, got {text!r}")
    if out[2] * out[5] > MAX_POINTS:
        raise argparse.ArgumentTypeError(f"{out[2] * out[5]} grid points, at most {MAX_POINTS}")
    return out




def per_core(what: str):
    """An argparse type: a whole number of ``what`` from 1 to the usable cores
    (:func:`granjax.schedule.usable_cores`)."""

    def parse(text):
        from ..schedule import usable_cores

        n = number(f"a number of {what}", lo=1, integer=True)(text)
        if n > usable_cores():
            raise argparse.ArgumentTypeError(f"at most the {usable_cores()} usable cores, got {n}")
        return n

    return parse


worker_count = per_core("workers")  # worker processes
device_count = per_core("devices")  # host devices


def seed_set(text):
    """argparse type: ``8`` (seeds 0..7) or ``3,5,9`` (those seeds) -> a tuple of seeds."""
    items = [t.strip() for t in text.split(",")]
    try:
        values = [int(t) for t in items]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a count (8: seeds 0-7) or seeds 3,5,9, got {text!r}") from None
    if len(values) == 1:
        if not 1 <= values[0] <= MAX_SEED_COUNT:
            raise argparse.ArgumentTypeError(f"a count of seeds is 1 to {MAX_SEED_COUNT}, got {values[0]}")
        return tuple(range(values[0]))
    if any(not 0 <= v <= MAX_SEED for v in values) or len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(f"seeds must be distinct, 0 to {MAX_SEED}, got {text!r}")
    return tuple(values)


def dask_address(text):
    """argparse type: ``tcp://HOST:PORT`` (a running Dask scheduler) or ``local:N``."""
    if text.startswith("local:"):
        n = text.split(":", 1)[1]
        if not n.isdigit() or not 1 <= int(n) <= 1024:
            raise argparse.ArgumentTypeError(f"local:N takes 1 to 1024 workers, got {text!r}")
        return text
    if not re.fullmatch(r"(tcp|tls|ucx|inproc)://[^\s]+", text):
        raise argparse.ArgumentTypeError(f"expected tcp://HOST:PORT or local:N, got {text!r}")
    return text


def host_devices(n):
    """On a CPU, split it into ``n`` (default: one per usable core) host devices for sharding.

    Must run before JAX starts its backend; an XLA_FLAGS setting of the user's wins.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        from ..schedule import usable_cores

        n = n or usable_cores()
        os.environ["XLA_FLAGS"] = (flags + f" --xla_force_host_platform_device_count={n}").strip()


def png_path(text):
    if not text.lower().endswith(".png"):
        raise argparse.ArgumentTypeError(f"output must end in .png, got {text!r}")
    return text


def out_path(text):
    if not text.endswith((".h5", ".hdf5")):
        raise argparse.ArgumentTypeError(f"output must end in .h5 or .hdf5, got {text!r}")
    return text


# The types several commands share.
SEED = number("an integer seed", lo=0, hi=MAX_SEED, integer=True)
GRAINS = number("a number of grains", lo=1, integer=True)
CYCLES = number("a number of cycles", lo=0, hi=MAX_CYCLES, lo_open=True)
MAX_HOURS = number("hours", lo=0, lo_open=True)  # --max-hours


def add_max_hours(parser, what: str) -> None:
    """The ETA guard's option, ``--max-hours`` (:func:`granjax.cli.checks.guard_steps`), of a
    command that computes ``what`` ("a run", "a sweep", ...)."""
    parser.add_argument("--max-hours", type=MAX_HOURS, default=DEFAULT_MAX_HOURS,
                        help=f"refuse {what} that would take longer, in hours, even at the fastest known speed "
                             f"(default {DEFAULT_MAX_HOURS:g})")
