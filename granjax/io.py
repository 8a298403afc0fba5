"""HDF5 output (h5py). The schema is documented in the README ("Output files").

A file is written under a temporary name in the same folder and renamed when
complete, so a file with the final name is always whole.
"""
from __future__ import annotations

import dataclasses
import datetime
import json
import os
import tempfile

import h5py
import numpy as np

SCHEMA = "granjax.run/1"

PARAM_SCALARS = ("youngs", "gamma_n", "gamma_s", "mu", "gravity", "amplitude", "omega",
                 "box_side", "wall_radius", "dt")


def _atomic_h5(path, write):
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=os.path.basename(path) + ".", suffix=".partial", dir=folder)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        with h5py.File(tmp, "w") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def scene_attrs(scene) -> dict:
    from . import __version__

    p = scene.params
    attrs = {
        "schema": SCHEMA,
        "granjax_version": __version__,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "units": "CGS (cm, g, s, dyn, erg)",
        "config": json.dumps(dataclasses.asdict(scene.config)),
        "steps_per_cycle": int(scene.steps_per_cycle),
        "seed": -1 if scene.seed is None else int(scene.seed),
        "n_grains": int(scene.n_grains),
        "frequency": float(scene.frequency),
    }
    for name in PARAM_SCALARS:
        attrs[name] = float(getattr(p, name))
    attrs["amplitude"] = float(scene.amplitude)  # as asked, not rounded to the run's dtype
    return attrs


def write_run(path, result, *, extra_attrs=None) -> None:
    """Write a :class:`granjax.simulate.RunResult` to ``path``."""
    scene, state = result.scene, result.state
    from .observables import run_summary

    summary = run_summary(result)

    def write(f):
        for k, v in scene_attrs(scene).items():
            f.attrs[k] = v
        f.attrs["summary"] = json.dumps(summary)
        for k, v in (extra_attrs or {}).items():
            f.attrs[k] = v
        d = f.create_group("disks")
        d["radius"] = np.asarray(scene.params.radius)
        d["mass"] = np.asarray(scene.params.mass)
        f["walls/position"] = scene.wall_positions()
        ini = f.create_group("initial")
        ini["position"], ini["velocity"], ini["spin"] = scene.position, scene.velocity, scene.spin
        fin = f.create_group("final")
        fin["position"] = np.asarray(state.position)
        fin["velocity"] = np.asarray(state.velocity)
        fin["spin"] = np.asarray(state.spin)
        fin.attrs["step"] = int(state.step)
        fin.attrs["time"] = float(state.step) * float(scene.params.dt)
        ts = f.create_group("timeseries")
        for k, v in result.records.items():
            ts[k] = np.asarray(v)
        for k, v in result.initial.items():
            ts.attrs["initial_" + k] = v
        if result.snapshots:
            sn = f.create_group("snapshots")
            for k, v in result.snapshots.items():
                sn[k] = v

    _atomic_h5(path, write)


def read_run(path) -> dict:
    """Everything in a run file as plain Python / numpy objects."""
    out = {}
    with h5py.File(path, "r") as f:
        out["attrs"] = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        out["summary"] = json.loads(out["attrs"]["summary"])
        out["config"] = json.loads(out["attrs"]["config"])

        def grab(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]

        f.visititems(grab)
    return out
