"""HDF5 output (h5py): every schema granjax writes, one atomic writer, and the output policy.

Schemas (docs/output-safety.md says what each holds and what is checked on reading):

- ``granjax.run/1``: one simulation (:func:`write_run`, :func:`read_run`);
- ``granjax.sweep/1``: a sweep store, one record per point (:func:`write_sweep`, :func:`read_sweep`);
- ``granjax.experiment/1``: the points of a figure script (:func:`write_experiment`);
- ``granjax.design/1``: a damper design's path, resumable (:func:`write_design`, :func:`read_design`).

A file is written under a temporary name (``NAME.XXXX.partial``) in the same folder and
renamed when complete (:func:`atomic_h5`), so a file with the final name is always whole.
The writer holds an OS lock on its temporary file while it writes; :func:`clean_partials`
removes the ``.partial`` files that no live writer holds (left by a killed run).

The output policy (:func:`check_output`), checked before any compute: the folder exists and
is writable (a probe file is created and removed there), the name is not a folder, and an
existing file is replaced only when the caller asks for it and it is granjax's own file of
the same schema. A sweep store's writer holds :class:`StoreLock` (see there why a sidecar
lock file and ``fcntl.flock``).
"""
from __future__ import annotations

import dataclasses
import datetime
import fcntl
import errno
import glob
import hashlib
import io as _stdio
import json
import math
import os
import re
import socket
import tempfile
import time as _time

import h5py
import numpy as np

from .observables import run_summary
from .scene import SceneError, __version__
from .walls import scene_walls

SCHEMA = RUN_SCHEMA = "granjax.run/1"
SWEEP_SCHEMA = "granjax.sweep/1"
EXPERIMENT_SCHEMA = "granjax.experiment/1"
DESIGN_SCHEMA = "granjax.design/1"
# One row of a design's path per iteration (granjax.design.optimise).
DESIGN_PATH_KEYS = ("u", "theta", "objective", "objective_stderr", "damping", "damping_stderr", "gradient",
                    "gradient_stderr", "u_next")
SCHEMA_NAMES = {RUN_SCHEMA: "a granjax run file", SWEEP_SCHEMA: "a granjax sweep store",
                EXPERIMENT_SCHEMA: "a granjax experiment file",
                DESIGN_SCHEMA: "a granjax design store", "png": "a PNG image", "gif": "a GIF image",
                "mp4": "an MP4 video", "xdmf": "a granjax XDMF sidecar", "extxyz": "a granjax extended-XYZ file"}
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# What granjax writes into the text files it makes (granjax.export), so that the output policy
# replaces its own XDMF sidecar or extended-XYZ file and nothing else of that name.
GENERATOR = "granjax"

PARAM_SCALARS = ("modulus", "gamma_n", "gamma_s", "mu", "g", "amplitude", "frequency", "omega",
                 "box_side", "wall_radius", "dt")

# The sweep store: a record per point; these observables per point (NaN where a point has none).
STATUS = ("pending", "ok", "failed")
SWEEP_FIELDS = ("damping", "damping_lab_frame", "wall_power", "dissipation_power", "power_mismatch",
                "max_collective_velocity", "balance_error", "max_overlap", "mean_sum_mv2", "dt", "steps",
                "wall_seconds")
_SWEEP_FLOATS = ("frequency", "velocity", "amplitude", "gamma", "scaled_amplitude", "scaled_frequency",
                 "error_step", "error_time") + SWEEP_FIELDS
_SWEEP_INTS = ("chain", "rung", "chain_start")
_SWEEP_TEXT = ("status", "message", "protocol")
_FIELD_KEYS = ("field_vx", "field_vy", "field_occupancy")
# Each ok point's end state (container frame, float as run; NaN for points not run or failed):
# (P, N, 2), (P, N, 2), (P, N), (P,). Stores written before these existed have none.
FINAL_KEYS = ("final_position", "final_velocity", "final_spin", "final_time")
# An ok point's damping b (1/s) must lie in [0, MAX_DAMPING]: the paper's b is 0.1-10 1/s;
# 1e6 1/s would be a bed that loses its energy within a microsecond.
MAX_DAMPING = 1e6


class FileError(SceneError):
    """A file granjax was asked to write or read is refused; the message is one line.

    ``kind`` names the reason (``"exists"``, ``"schema"``, ``"folder"``, ``"locked"``,
    ``"damaged"``, ...) so that a front end can word it in its own terms.
    """

    def __init__(self, message, *, kind="file", path=None):
        super().__init__(message)
        self.kind, self.path = kind, path


# --- writing ---------------------------------------------------------------------------

# A temporary file is named ``.NAME.granjax-PID-XXXXXXXX.partial`` beside its target: hidden, and
# a name no user file has by accident; :func:`clean_partials` removes only names of that form.
_PARTIAL_TAG = ".granjax-"
# Where a result goes when its target cannot take it (disk full, quota, folder gone): this
# folder, or ``$GRANJAX_RESCUE_DIR``.
RESCUE_ENV = "GRANJAX_RESCUE_DIR"
# The root attribute that seals an HDF5 file granjax writes: the SHA-256 of its data.
CHECKSUM_ATTR = "checksum"
# The first granjax version that seals every HDF5 file it writes: a file of this version or
# later without a checksum was not written whole by granjax.
SEALED_SINCE = (0, 2)


class WriteError(FileError):
    """A file could not be written (disk full, quota, folder removed): the target is untouched
    and the bytes that were to go there are kept at ``rescued`` (None if even that failed)."""

    def __init__(self, path, error, rescued):
        reason = os.strerror(error.errno) if getattr(error, "errno", None) else str(error)
        kept = (f"the result is kept in {rescued}" if rescued else
                f"it could not be kept in the rescue folder either (set {RESCUE_ENV} to a folder with room)")
        super().__init__(f"cannot write {path} ({reason}); {kept}", kind="write", path=path)
        self.rescued = rescued


def _partial(path):
    """A new temporary file beside ``path``, locked (flock) by this process while it writes."""
    folder = os.path.dirname(os.path.abspath(path))
    prefix = "." + os.path.basename(path) + _PARTIAL_TAG + f"{os.getpid()}-"
    fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=".partial", dir=folder)
    fcntl.flock(fd, fcntl.LOCK_EX)
    umask = os.umask(0)
    os.umask(umask)
    os.fchmod(fd, 0o666 & ~umask)
    return fd, tmp


def _commit(fd, tmp, path, write):
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    finally:
        os.close(fd)  # releases the flock


def _write_all(fd, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]
    os.fsync(fd)


def _place(path, data: bytes) -> None:
    """``data`` into ``path`` by a temporary file and a rename; OSError if the folder cannot
    take it (the target is then untouched and no temporary file is left)."""
    folder = os.path.dirname(os.path.abspath(path))
    st = os.statvfs(folder)
    if len(data) > st.f_bavail * st.f_frsize:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), path)
    fd, tmp = _partial(path)
    _commit(fd, tmp, path, lambda name: _write_all(fd, data))


def rescue_folder() -> str:
    """Where results that could not be written are kept (``$GRANJAX_RESCUE_DIR`` or
    ``granjax-rescued`` in the system's temporary folder)."""
    return os.environ.get(RESCUE_ENV) or os.path.join(tempfile.gettempdir(), "granjax-rescued")


def _rescue(path, data: bytes):
    """Keep ``data`` meant for ``path`` in :func:`rescue_folder`; its path, or None."""
    folder = rescue_folder()
    stamp = _time.strftime("%Y%m%dT%H%M%S")
    target = os.path.join(folder, f"{stamp}-{os.getpid()}-{os.path.basename(path)}")
    try:
        os.makedirs(folder, exist_ok=True)
        _place(target, data)
    except OSError:
        return None
    return target


def write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically; :class:`WriteError` (the data rescued) if the
    folder cannot take it."""
    path = os.fspath(path)
    try:
        _place(path, data)
    except OSError as e:
        raise WriteError(path, e, _rescue(path, data)) from None


def _digest(f) -> str:
    """SHA-256 of an HDF5 file's content as read back: every dataset (name, dtype, shape,
    values) and every attribute but the checksum itself, in name order."""
    h = hashlib.sha256()

    def value(v):
        a = np.asarray(v)
        if a.dtype.kind in "OSU":
            return "\x1f".join(x.decode("utf-8", "surrogateescape") if isinstance(x, bytes) else str(x)
                                for x in a.ravel()).encode("utf-8", "surrogateescape")
        return a.dtype.str.encode() + a.tobytes()

    def attrs(obj):
        for k in sorted(obj.attrs):
            if not (obj.name == "/" and k == CHECKSUM_ATTR):
                h.update(b"@" + k.encode() + b"=" + value(obj.attrs[k]))

    attrs(f)
    names = []
    f.visit(names.append)
    for name in sorted(names):
        obj = f[name]
        h.update(b"/" + name.encode())
        if isinstance(obj, h5py.Dataset):
            h.update(f"{obj.dtype}{obj.shape}".encode() + value(obj[()]))
        attrs(obj)
    return "sha256:" + h.hexdigest()


def seal(path) -> None:
    """Seal an HDF5 file anew (its :data:`CHECKSUM_ATTR`) after a deliberate edit with h5py;
    without it, every granjax reader refuses the edited file as damaged."""
    with h5py.File(os.fspath(path), "r+") as f:
        f.attrs[CHECKSUM_ATTR] = _digest(f)


def h5_image(write) -> bytes:
    """An HDF5 file made in memory by ``write(h5py.File)`` and sealed with its checksum."""
    with h5py.File(f"granjax-{id(write)}.h5", "w", driver="core", backing_store=False) as f:
        write(f)
        f.attrs[CHECKSUM_ATTR] = _digest(f)
        f.flush()
        return f.id.get_file_image()


def atomic_h5(path, write) -> None:
    """Write an HDF5 file made by ``write(h5py.File)``: built and sealed in memory
    (:func:`h5_image`), then :func:`write_bytes` (temporary name, rename). A full disk raises
    :class:`WriteError` with the file kept in the rescue folder, never a half-written target."""
    write_bytes(path, h5_image(write))


def atomic_file(path, write) -> None:
    """Write a file by ``write(name)`` (a writer that opens the name itself: matplotlib's movie
    writers, ffmpeg) under a temporary name in the same folder, then rename it to ``path``.
    The temporary name ends in ``.partial``: give the writer its format explicitly. A write
    that fails for room raises :class:`WriteError` (nothing to rescue: the writer streams)."""
    path = os.fspath(path)
    fd, tmp = _partial(path)
    try:
        _commit(fd, tmp, path, write)
    except OSError as e:
        if e.errno in (errno.ENOSPC, errno.EDQUOT, errno.ENOENT, errno.EROFS, errno.EIO):
            raise WriteError(path, e, None) from None
        raise


def atomic_text(path, write) -> None:
    """Write a text file (UTF-8) by ``write(file object)``: made in memory, then :func:`write_bytes`."""
    buffer = _stdio.StringIO(newline="")
    write(buffer)
    write_bytes(path, buffer.getvalue().encode("utf-8"))


def atomic_binary(path, write) -> None:
    """Write a binary file (a PNG figure) by ``write(file object)``: made in memory, then
    :func:`write_bytes`."""
    buffer = _stdio.BytesIO()
    write(buffer)
    write_bytes(path, buffer.getvalue())


def clean_partials(path) -> list:
    """Remove the temporary files that killed writers of ``path`` left: only names of granjax's
    form (``.NAME.granjax-PID-XXXXXXXX.partial``) that no live writer holds (flock)."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    base = os.path.basename(path)
    own = re.compile(re.escape("." + base + _PARTIAL_TAG) + r"\d+-[A-Za-z0-9_]{8}\.partial\Z")
    removed = []
    for tmp in glob.glob(os.path.join(glob.escape(folder), glob.escape("." + base + _PARTIAL_TAG) + "*.partial")):
        if not own.match(os.path.basename(tmp)):
            continue
        try:
            fd = os.open(tmp, os.O_RDONLY)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)  # a live writer holds it
            continue
        try:
            os.remove(tmp)
            removed.append(tmp)
        except OSError:
            pass
        finally:
            os.close(fd)
    return removed


# --- the output policy -------------------------------------------------------------------


def _media_kind(head: bytes):
    """``"png"``, ``"gif"`` or ``"mp4"`` by the file's signature; ``"xdmf"`` or ``"extxyz"`` for
    the text files granjax writes (they name :data:`GENERATOR`); else None."""
    if head.startswith(_PNG_SIGNATURE):
        return "png"
    if head[:6] in (b"GIF87a", b"GIF89a"):
        return "gif"
    if head[4:8] == b"ftyp":
        return "mp4"
    if b"<Xdmf" in head and f'Name="generator" Value="{GENERATOR}'.encode() in head:
        return "xdmf"
    lines = head.split(b"\n", 2)
    if len(lines) > 2 and lines[0].strip().isdigit() and f"generator={GENERATOR}".encode() in lines[1]:
        return "extxyz"
    return None


def file_schema(path):
    """What a file is: ``"png"``, ``"gif"``, ``"mp4"`` by its signature, ``"xdmf"`` or
    ``"extxyz"`` for granjax's own text exports, else the ``schema`` attribute of an HDF5
    file, or None (not HDF5, unreadable, no schema)."""
    try:
        with open(path, "rb") as fh:
            kind = _media_kind(fh.read(4096))
            if kind is not None:
                return kind
    except OSError:
        return None
    try:
        with h5py.File(path, "r") as f:
            s = f.attrs.get("schema")
    except (OSError, ValueError, KeyError, RuntimeError):
        return None
    return s.decode() if isinstance(s, bytes) else (str(s) if s is not None else None)


def check_target(path) -> str:
    """Refuse an output that cannot be created: the folder must exist and take a probe file,
    the name must not be a folder. Returns the path. Raises :class:`FileError`."""
    path = os.fspath(path)
    if not path or path.endswith(os.sep):
        raise FileError(f"{path!r} is not a file name", kind="name", path=path)
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.exists(folder):
        raise FileError(f"folder {folder} does not exist", kind="folder", path=path)
    if not os.path.isdir(folder):
        raise FileError(f"{folder} is a file, not a folder", kind="folder", path=path)
    if os.path.isdir(path):
        raise FileError(f"{path} is a folder, not a file", kind="isdir", path=path)
    if os.path.exists(path) and not os.path.isfile(path):
        raise FileError(f"{path} is not a regular file", kind="isdir", path=path)
    try:
        fd, probe = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".probe", dir=folder)
        os.close(fd)
        os.remove(probe)
    except OSError as e:
        raise FileError(f"cannot write in folder {folder} ({e.strerror or e})", kind="unwritable",
                        path=path) from None
    return path


def check_output(path, *, schema, overwrite=False) -> str:
    """The output policy for a file of ``schema`` (an HDF5 schema, or a kind of
    :func:`file_schema`: ``"png"``, ``"gif"``, ``"mp4"``, ``"xdmf"``, ``"extxyz"``) that will be
    written whole at ``path``.

    :func:`check_target`; then an existing file is refused unless ``overwrite``, and even
    then unless it is granjax's own file of the same ``schema``; then the ``.partial``
    files of killed writers are removed. Raises :class:`FileError`.
    """
    path = check_target(path)
    if os.path.exists(path):
        if not overwrite:
            raise FileError(f"{path} exists; granjax does not replace it unless asked to", kind="exists",
                            path=path)
        found = file_schema(path)
        if found != schema:
            what = SCHEMA_NAMES.get(found, "not a granjax file" if found is None else f"of schema {found}")
            raise FileError(f"{path} is {what}; granjax replaces only {SCHEMA_NAMES.get(schema, schema)} there",
                            kind="schema", path=path)
    clean_partials(path)
    return path


class StoreLock:
    """An exclusive lock for the one writer of a file, held from before its first write.

    Mechanism: ``fcntl.flock`` on a sidecar ``PATH.lock``. The lock belongs to the open file,
    so the OS releases it when the process dies, ``kill -9`` included: a stale sidecar is
    simply locked again by the next writer. It lives beside the store, not in it, because
    the store is replaced by rename after every batch (a lock on the store's inode, such as
    HDF5's own file locking, would be lost at the first rename) and because it must exist
    before the store does. The holder's pid and host are written into the sidecar for the
    refusal message; the ``filelock`` package, which uses the same flock, truncates the file
    on every attempt and would erase them. On release the sidecar is removed; a writer that
    locked a sidecar just unlinked by another checks that its file is still the one at the
    path (same inode) and retries otherwise.
    """

    def __init__(self, path):
        self.path = os.fspath(path)
        self.lock_path = self.path + ".lock"
        self._fd = None

    def acquire(self) -> "StoreLock":
        while self._fd is None:
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                holder = self._holder(fd)
                os.close(fd)
                raise FileError(f"{self.path} is being written by another granjax process ({holder}); "
                                f"wait for it to finish or choose another output", kind="locked",
                                path=self.path) from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.lock_path).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # the holder released and removed it between our open and flock
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname()}).encode())
            self._fd = fd
        return self

    @staticmethod
    def _holder(fd):
        try:
            d = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
            return f"pid {d['pid']} on host {d['host']}"
        except (OSError, ValueError, KeyError, UnicodeDecodeError):
            return "holder unknown"

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            os.remove(self.lock_path)
        except OSError:
            pass
        os.close(self._fd)
        self._fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()

    def __del__(self):
        self.release()


# --- the run file ---------------------------------------------------------------------------


def _seed_attr(seed):
    if seed is None:
        return -1
    seed = int(seed)
    return seed if -2**63 <= seed < 2**63 else str(seed)  # HDF5 integers are 64-bit


def scene_attrs(scene) -> dict:
    p = scene.params
    attrs = {
        "schema": RUN_SCHEMA,
        "granjax_version": __version__,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "units": "CGS (cm, g, s, dyn, erg)",
        "config": json.dumps(dataclasses.asdict(scene.config)),
        "steps_per_cycle": int(scene.steps_per_cycle),
        "seed": _seed_attr(scene.seed),
        "n_grains": int(scene.n_grains),
        "frequency": float(scene.frequency),
    }
    for name in PARAM_SCALARS:
        attrs[name] = float(getattr(p, name))
    attrs["amplitude"] = float(scene.amplitude)  # as asked, not rounded to the run's dtype
    return attrs


def _write_h5(path, schema, overwrite, write) -> None:
    """The output policy (:func:`check_output`: an existing file only with ``overwrite`` and
    only granjax's own of ``schema``), then :func:`atomic_h5`."""
    atomic_h5(check_output(path, schema=schema, overwrite=overwrite), write)


def write_run(path, result, *, extra_attrs=None, overwrite=False) -> None:
    """Write a :class:`granjax.engine.RunResult` to ``path`` (schema ``granjax.run/1``); an
    existing file is replaced only with ``overwrite`` and only if it is a run file."""
    scene, state = result.scene, result.state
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
        f["walls/position"] = scene_walls(scene)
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
            # the container's lab-frame position x(t) = A sin(omega t) and velocity at each snapshot
            # (positions + container_position e_x are the lab-frame positions)
            t = np.asarray(result.snapshots["time"], np.float64)
            omega = 2.0 * math.pi * float(scene.frequency)
            sn["container_position"] = float(scene.amplitude) * np.sin(omega * t)
            sn["container_velocity"] = float(scene.amplitude) * omega * np.cos(omega * t)

    _write_h5(path, RUN_SCHEMA, overwrite, write)


def _version(text) -> tuple:
    try:
        return tuple(int(x) for x in str(text).split(".")[:2])
    except ValueError:
        return (0, 0)


def verify(f, path) -> None:
    """Check an open HDF5 file's seal (:data:`CHECKSUM_ATTR`) against its content; a file of a
    sealing granjax version without one, or one whose data no longer match it, is refused
    (:class:`FileError`, kind ``"damaged"``). Files of earlier versions carry none."""
    stored = f.attrs.get(CHECKSUM_ATTR)
    if stored is None:
        if _version(f.attrs.get("granjax_version", "0.0")) >= SEALED_SINCE:
            raise FileError(f"{path} is damaged: it carries no checksum", kind="damaged", path=path)
        return
    stored = stored.decode() if isinstance(stored, bytes) else str(stored)
    try:
        found = _digest(f)
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as e:
        raise FileError(f"{path} is damaged: its data do not read ({type(e).__name__})", kind="damaged",
                        path=path) from None
    if found != stored:
        raise FileError(f"{path} is damaged: its data do not match its checksum (changed or corrupted "
                        f"since granjax wrote it)", kind="damaged", path=path)


def open_checked(path, schema):
    """``h5py.File(path, "r")`` of a file that must be granjax's ``schema``, its checksum
    verified (:func:`verify`); :class:`FileError` (one line) if not."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise FileError(f"{path} is a folder, not {SCHEMA_NAMES[schema]}", kind="isdir", path=path)
    if not os.path.exists(path):
        raise FileError(f"no such file {path}", kind="missing", path=path)
    try:
        f = h5py.File(path, "r")
    except (OSError, ValueError) as e:
        raise FileError(f"{path} is not an HDF5 file (empty, truncated or another format: "
                        f"{str(e).splitlines()[0][:80]})", kind="damaged", path=path) from None
    try:
        found = f.attrs.get("schema")
        found = found.decode() if isinstance(found, bytes) else found
        if found != schema:
            what = SCHEMA_NAMES.get(found, "not a granjax file" if found is None else f"of schema {found}")
            raise FileError(f"{path} is {what}, not {SCHEMA_NAMES[schema]}", kind="schema", path=path)
        verify(f, path)
    except FileError:
        f.close()
        raise
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as e:
        f.close()
        raise FileError(f"{path} is damaged ({type(e).__name__})", kind="damaged", path=path) from None
    except BaseException:
        f.close()
        raise
    return f


def read_run(path) -> dict:
    """Everything in a run file as plain Python / numpy objects."""
    out = {}
    with open_checked(path, RUN_SCHEMA) as f:
        out["attrs"] = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        out["summary"] = json.loads(out["attrs"]["summary"])
        out["config"] = json.loads(out["attrs"]["config"])

        def grab(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]

        f.visititems(grab)
    return out


# --- the sweep store -----------------------------------------------------------------------


def write_sweep(path, *, spec_json, records, chain_states, capacities, field_cells, overwrite=False) -> None:
    """The whole sweep store (schema ``granjax.sweep/1``), atomically; an existing file is
    replaced only with ``overwrite`` and only if it is a sweep store."""
    n = len(records)

    def write(f):
        f.attrs["schema"] = SWEEP_SCHEMA
        f.attrs["spec"] = spec_json
        f.attrs["granjax_version"] = __version__
        f.attrs["units"] = "CGS (cm, g, s, dyn, erg)"
        f.attrs["capacities"] = np.asarray(capacities, np.int64).reshape(-1, 3)
        g = f.create_group("points")
        for k in _SWEEP_FLOATS:
            g[k] = np.asarray([float(r.get(k, np.nan)) for r in records], np.float64)
        g["chain"] = np.asarray([r["chain"] for r in records], np.int32)
        g["rung"] = np.asarray([r["rung"] for r in records], np.int32)
        g["chain_start"] = np.asarray([int(r.get("chain_start", 0)) for r in records], np.int32)
        # the seed of each record (a seed ensemble); stores written before it hold the spec's one seed
        g["seed"] = np.asarray([int(r.get("seed", 0)) for r in records], np.int64)
        for k in _SWEEP_TEXT:
            g[k] = np.asarray([r[k] for r in records], dtype=h5py.string_dtype())
        if field_cells:
            for k in _FIELD_KEYS:
                g[k] = np.stack([np.asarray(r.get(k, np.full((field_cells, field_cells), np.nan)), np.float64)
                                 for r in records]) if n else np.zeros((0, field_cells, field_cells))
        write_final_states(g, records)
        ch = f.create_group("chains")
        for c, st in chain_states.items():
            h = ch.create_group(str(c))
            for k in ("position", "velocity", "spin"):
                h[k] = np.asarray(st[k], np.float64)
            h.attrs["rung"] = int(st["rung"])

    _write_h5(path, SWEEP_SCHEMA, overwrite, write)


def write_final_states(group, records) -> None:
    """``points/final_*`` (:data:`FINAL_KEYS`) from the records that hold an end state; NaN rows
    for the others. Nothing is written when no record holds one."""
    kept = [np.asarray(r["final_position"]) for r in records if np.ndim(r.get("final_position")) == 2]
    if not kept:
        return
    n = kept[0].shape[0]
    dtype = kept[0].dtype if kept[0].dtype in (np.float32, np.float64) else np.float64
    for k, shape in (("final_position", (n, 2)), ("final_velocity", (n, 2)), ("final_spin", (n,)), ("final_time", ())):
        rows = [np.asarray(r[k], dtype) if r.get(k) is not None and np.shape(r[k]) == shape
                else np.full(shape, np.nan, dtype) for r in records]
        group[k] = np.stack(rows)


def read_sweep(path) -> dict:
    """A sweep store's content, checked: ``spec`` (dict), ``capacities`` (rows of 3 ints),
    ``columns`` (name -> array, one row per point), ``chains`` (index -> state dict).

    Refused with :class:`FileError` (one line): not a file, not HDF5, another schema, a
    missing or misshapen dataset, an unknown status, an ok point whose drive or damping is
    not finite and in range (b in [0, MAX_DAMPING]), a chain state that is not finite.
    """
    path = os.fspath(path)
    try:
        with open_checked(path, SWEEP_SCHEMA) as f:
            spec = json.loads(f.attrs["spec"])
            capacities = np.asarray(f.attrs.get("capacities", np.zeros((0, 3))), np.int64).reshape(-1, 3)
            cols = {k: f["points"][k][()] for k in f["points"]}
            chains = {int(c): {"rung": int(h.attrs["rung"]),
                               **{k: np.asarray(h[k][()], np.float64) for k in ("position", "velocity", "spin")}}
                      for c, h in f["chains"].items()}
    except FileError:
        raise
    except (KeyError, OSError, ValueError, TypeError, RuntimeError) as e:
        raise FileError(f"{path} is a damaged sweep store ({type(e).__name__}: "
                        f"{str(e).splitlines()[0][:80] if str(e) else 'unreadable'})", kind="damaged",
                        path=path) from None
    _check_sweep(path, spec, cols, chains)
    return {"spec": spec, "capacities": capacities, "columns": cols, "chains": chains}


def _damaged(path, what):
    return FileError(f"{path} is a damaged sweep store: {what}", kind="damaged", path=path)


def _check_sweep(path, spec, cols, chains):
    if not isinstance(spec, dict) or not isinstance(spec.get("frequencies"), list):
        raise _damaged(path, "its spec is not a sweep's")
    missing = [k for k in _SWEEP_FLOATS + _SWEEP_INTS + _SWEEP_TEXT if k not in cols]
    if missing:
        raise _damaged(path, f"no dataset points/{missing[0]}")
    n = cols["frequency"].shape[0] if cols["frequency"].ndim == 1 else -1
    expected = len(spec["frequencies"]) * (len(spec.get("velocities", [])) if spec.get("protocol") == "slow" else 1)
    expected *= max(1, len(spec.get("seeds") or ()))  # a record per point and seed
    if n != expected:
        raise _damaged(path, f"{n} points where its spec has {expected}")
    for k, v in cols.items():
        if v.shape[:1] != (n,) or (k in _FIELD_KEYS and v.ndim != 3):
            raise _damaged(path, f"points/{k} has shape {v.shape} for {n} points")
    if "final_position" in cols:
        shape = cols["final_position"].shape
        want = {"final_position": shape, "final_velocity": shape, "final_spin": shape[:2], "final_time": shape[:1]}
        for k, s in want.items():
            if len(shape) != 3 or shape[2] != 2 or k not in cols or cols[k].shape != s:
                raise _damaged(path, f"points/{k} has shape {cols[k].shape if k in cols else None} (expected "
                                     f"{s}: a state of {shape[1:2]} disks per point)")
    status = np.asarray([s.decode() if isinstance(s, bytes) else str(s) for s in cols["status"]])
    unknown = sorted(set(status) - set(STATUS))
    if unknown:
        raise _damaged(path, f"unknown status {unknown[0]!r}")
    ok = status == "ok"
    for k, lo, hi in (("frequency", 0.0, math.inf), ("velocity", 0.0, math.inf), ("damping", 0.0, MAX_DAMPING)):
        v = cols[k][ok].astype(np.float64)
        bad = ~(np.isfinite(v) & (v >= lo) & (v <= hi))
        if k != "damping":
            bad |= v == 0
        if bad.any():
            i = int(np.flatnonzero(ok)[np.argmax(bad)])
            raise _damaged(path, f"point {i} is marked ok with {k} {cols[k][i]!r} (finite, in "
                                 f"[{lo:g}, {hi:g}] expected)")
    for c, st in chains.items():
        if not all(np.all(np.isfinite(st[k])) for k in ("position", "velocity", "spin")):
            raise _damaged(path, f"chain {c}'s end state is not finite")


# --- the experiment file -----------------------------------------------------------------------


def write_experiment(path, *, attrs, columns, text_columns, fields, overwrite=False) -> None:
    """A figure script's points (schema ``granjax.experiment/1``), atomically (an existing file
    only with ``overwrite``, and only an experiment file).

    ``columns``: name -> list of values per point (``text_columns`` as strings, the rest as
    float64); ``fields``: point index -> dict of velocity-field arrays and scalars.
    """
    def write(f):
        f.attrs["schema"] = EXPERIMENT_SCHEMA
        f.attrs["granjax_version"] = __version__
        f.attrs["created"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        f.attrs["units"] = "CGS (cm, g, s, dyn, erg)"
        for k, v in attrs.items():
            f.attrs[k] = v
        points = f.create_group("points")
        for k, values in columns.items():
            if k in text_columns:
                points.create_dataset(k, data=np.array([str(v) for v in values], dtype=h5py.string_dtype()))
            else:
                points.create_dataset(k, data=np.asarray(values, np.float64))
        if fields:
            group = f.create_group("fields")
            for index, field in fields.items():
                g = group.create_group(f"point_{index}")
                for key in ("vx", "vy", "occupancy", "x", "y"):
                    g.create_dataset(key, data=np.asarray(field[key], np.float64))
                for key in ("max_collective_velocity", "frequency", "velocity"):
                    g.attrs[key] = float(field[key])

    _write_h5(path, EXPERIMENT_SCHEMA, overwrite, write)


# --- the design store ----------------------------------------------------------------------


def write_design(path, *, names, lower, upper, rows, optimiser, attrs, overwrite=False) -> None:
    """A design's path so far (schema ``granjax.design/1``), atomically: ``rows`` (one dict of
    :data:`DESIGN_PATH_KEYS` per iteration), the optimiser's state leaves, the bounds. An
    existing file is replaced only with ``overwrite`` and only if it is a design store."""
    def write(f):
        f.attrs["schema"] = DESIGN_SCHEMA
        f.attrs["granjax_version"] = __version__
        f.attrs["units"] = "CGS (cm, g, s); damping b in 1/s"
        for k, v in attrs.items():
            f.attrs[k] = v
        f.attrs["names"] = ",".join(names)
        f["lower"], f["upper"] = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
        for key in DESIGN_PATH_KEYS:
            f[f"path/{key}"] = np.asarray([r[key] for r in rows], np.float64)
        for k, leaf in enumerate(optimiser):
            f[f"optimiser/{k}"] = np.asarray(leaf)

    _write_h5(path, DESIGN_SCHEMA, overwrite, write)


def annotate_design(path, **attrs) -> None:
    """Add attributes (JSON-able values, stored as JSON text) to a design store, atomically."""
    def write(f):
        with open_checked(path, DESIGN_SCHEMA) as src:
            for k, v in src.attrs.items():
                f.attrs[k] = v
            for k in src:
                src.copy(src[k], f, name=k)
        for k, v in attrs.items():
            f.attrs[k] = json.dumps(v)

    _write_h5(path, DESIGN_SCHEMA, True, write)


def read_design(path) -> dict:
    """``names``, ``lower``, ``upper``, ``attrs``, ``rows`` and ``optimiser`` (leaves) of a
    design store; :class:`FileError` for another schema or a damaged store."""
    f = open_checked(path, DESIGN_SCHEMA)
    try:
        with f:
            names = tuple(str(f.attrs["names"]).split(","))
            cols = {k: f[f"path/{k}"][()] for k in DESIGN_PATH_KEYS}
            n = len(cols["u"])
            if any(len(v) != n for v in cols.values()) or not all(np.all(np.isfinite(v)) for v in cols.values()):
                raise _damaged(path, "its path columns differ in length or hold non-finite values")
            return {"names": names, "lower": f["lower"][()], "upper": f["upper"][()],
                    "attrs": {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()},
                    "rows": [{k: cols[k][i] for k in DESIGN_PATH_KEYS} for i in range(n)],
                    "optimiser": [f[f"optimiser/{k}"][()] for k in range(len(f.get("optimiser", {})))]}
    except KeyError as e:
        raise _damaged(path, f"it lacks {e}") from None
