"""File safety for everything granjax writes and reads, JAX-free: atomic writes, the rescue
folder, checksums, the output policy and the writer lock (docs/output-safety.md).

A file is made whole in memory and written under a temporary name (``.NAME.granjax-PID-XXXXXXXX.partial``)
in the same folder, then renamed (:func:`write_bytes`; :func:`atomic_h5` for HDF5, sealed with a
checksum by :func:`h5_image`), so a file with the final name is always whole. The writer holds
an OS lock on its temporary file while it writes; :func:`clean_partials` removes the
``.partial`` files that no live writer holds (left by a killed run). A write that fails for
room raises :class:`WriteError` with the bytes kept in :func:`rescue_folder`.

The output policy (:func:`check_output`), checked before any compute: the folder exists and
is writable (a probe file is created and removed there), the name is not a folder, and an
existing file is replaced only when the caller asks for it and it is granjax's own file of
the same schema. A file's one writer holds :class:`StoreLock` (see there why a sidecar
lock file and ``fcntl.flock``). A reader opens an HDF5 file by :func:`open_checked`: its
schema and its checksum are checked. The schemas themselves are :mod:`granjax.io`'s.
"""
from __future__ import annotations

import errno
import fcntl
import glob
import hashlib
import io as _stdio
import json
import os
import re
import socket
import tempfile
import time as _time

import h5py
import numpy as np

from .constants import SCHEMA_NAMES
from .errors import SceneError

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# What granjax writes into the text files it makes (granjax.export), so that the output policy
# replaces its own XDMF sidecar or extended-XYZ file and nothing else of that name.
GENERATOR = "granjax"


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
    files of killed writers are removed.

    Args:
      path, schema, overwrite: the target; its schema; whether granjax's own file may be replaced.

    Returns:
      the path, a str (a refused target: :class:`FileError`, one line)."""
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


# --- reading -------------------------------------------------------------------------------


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
    verified (:func:`verify`); :class:`FileError` (one line) if not.

    Args:
      path, schema: the file; its schema (``granjax.run/1``, ...).

    Returns:
      the open ``h5py.File``, for the caller to close."""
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
