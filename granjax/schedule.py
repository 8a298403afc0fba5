"""Tasks of uneven cost on worker processes or a Dask cluster; the caller stays the one writer.

A :class:`Task` is a module-level function and its payload (a batch of fast-cooling points,
a slow-cooling chain: :mod:`granjax.sweep` makes them) with an estimated cost. The function
runs as ``fn(payload, emit)``: ``emit(message)`` hands a partial result (a chain's finished
rung) to the caller as it happens, the return value is the task's last word. Three ways to
run the same tasks, longest first, with the same numbers:

- ``workers=1``: in this process, one after another (no pool, nothing to pickle);
- ``workers=N``: N worker processes started with ``spawn`` (each its own JAX, pinned to one
  usable core, single-device). A worker that dies (SIGKILL, out of memory) loses only its
  task in flight: the task is rebuilt by ``rebuild`` (a chain resumes at its first pending
  rung) and run again, ``retries`` times at most, then given up (``on_lost``);
- ``dask="tcp://HOST:8786"`` or ``dask="local:N"``: the tasks are submitted to a
  ``dask.distributed`` Client (imported only then); Dask reschedules the tasks of a lost
  worker itself and gives up after its ``allowed-failures`` (``KilledWorker``).

A task's result depends only on its payload (the point's seed and the batch it is in),
never on where or beside what it ran: workers take no state from each other (in particular
no neighbour capacities compiled for other tasks).
"""
from __future__ import annotations

import dataclasses
import os
import re
import traceback
from typing import Any, Callable, Optional, Sequence

from .errors import SceneError

RETRIES = 2  # a task whose worker died is run again at most this many times
DASK_CONNECT_TIMEOUT = 5.0  # s: a Dask scheduler that has not answered by then is refused


class ClusterError(SceneError):
    """No Dask scheduler answers at the address given (one line)."""


def usable_cores() -> int:
    """The cores this process may run on (``taskset`` and cgroup CPU sets count), at least 1."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except (AttributeError, OSError):  # no affinity interface (macOS, Windows)
        return os.cpu_count() or 1


def core_list() -> list:
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return list(range(os.cpu_count() or 1))


@dataclasses.dataclass
class Task:
    """One unit of work: ``fn(payload, emit)`` (``fn`` importable by name in a worker),
    ``cost`` (any unit: larger runs earlier), ``key`` (the caller's handle, also the tie
    break of the order)."""

    key: Any
    fn: Callable
    payload: Any
    cost: float
    attempts: int = 0


@dataclasses.dataclass
class Handlers:
    """What the caller does with results: ``on_emit(task, message)``, ``on_done(task, result)``;
    ``rebuild(task)``: the task again after its worker died (None: nothing left of it);
    ``on_lost(task, reason)``: a task given up after its retries."""

    on_emit: Callable
    on_done: Callable
    rebuild: Callable = lambda task: task
    on_lost: Callable = lambda task, reason: None


def order(tasks: Sequence[Task]) -> list:
    """Longest first (by cost); ties in the order given."""
    return [t for _, t in sorted(enumerate(tasks), key=lambda p: (-p[1].cost, p[0]))]


def run_tasks(tasks: Sequence[Task], handlers: Handlers, *, workers: int = 1, dask: Optional[str] = None,
              retries: int = RETRIES) -> dict:
    """Run every task; returns counts: ``done``, ``resubmitted``, ``lost``."""
    tasks = order(tasks)
    if dask:
        return run_dask(tasks, handlers, dask)
    if workers <= 1:
        for t in tasks:
            handlers.on_done(t, t.fn(t.payload, lambda m, t=t: handlers.on_emit(t, m)))
        return {"done": len(tasks), "resubmitted": 0, "lost": 0}
    import jax

    pool = Pool(min(workers, max(len(tasks), 1)), x64=bool(jax.config.jax_enable_x64))
    try:
        return pool.run(tasks, handlers, retries)
    finally:
        pool.close()


# --- worker processes --------------------------------------------------------------------


def worker_main(conn, core, x64):
    """A worker process: one device, one core, then tasks from ``conn`` until None. Ctrl-C is
    the parent's to act on (it ends the workers): a worker ignores SIGINT."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    flags = re.sub(r"--xla_force_host_platform_device_count=\d+", "", os.environ.get("XLA_FLAGS", ""))
    os.environ["XLA_FLAGS"] = flags.strip()
    if core is not None:
        try:
            os.sched_setaffinity(0, {core})
        except (AttributeError, OSError):
            pass
    import jax

    jax.config.update("jax_enable_x64", bool(x64))
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        tid, fn, payload = msg
        try:
            result = fn(payload, lambda m: conn.send(("emit", tid, m)))
            conn.send(("done", tid, result))
        except BaseException:  # noqa: BLE001 (the parent decides; this worker carries on)
            conn.send(("error", tid, traceback.format_exc()))


@dataclasses.dataclass
class Slot:
    """A worker process and the task it runs (None: idle)."""

    core: Optional[int]
    proc: Any = None
    conn: Any = None
    task: Optional[Task] = None


class Pool:
    """N spawned worker processes, one task each at a time, restarted when they die."""

    def __init__(self, n: int, *, x64: bool):
        import multiprocessing

        self.ctx = multiprocessing.get_context("spawn")
        self.x64 = x64
        cores = core_list()
        self.slots = [Slot(cores[k % len(cores)] if len(cores) >= n else None) for k in range(n)]
        for s in self.slots:
            self.start(s)

    def start(self, slot: Slot):
        parent, child = self.ctx.Pipe()
        slot.proc = self.ctx.Process(target=worker_main, args=(child, slot.core, self.x64), daemon=True)
        slot.proc.start()
        child.close()
        slot.conn, slot.task = parent, None

    def pids(self) -> list:
        return [s.proc.pid for s in self.slots]

    def run(self, tasks, handlers: Handlers, retries: int) -> dict:
        from multiprocessing.connection import wait

        queue = list(tasks)
        counts = {"done": 0, "resubmitted": 0, "lost": 0}
        while queue or any(s.task is not None for s in self.slots):
            for s in self.slots:
                if s.task is None and queue:
                    s.task = queue.pop(0)
                    try:
                        s.conn.send((id(s.task), s.task.fn, s.task.payload))
                    except OSError:  # it died idle: its sentinel says so next, and the task goes again
                        pass
            ready = set(wait([s.conn for s in self.slots] + [s.proc.sentinel for s in self.slots]))
            for s in self.slots:
                if s.conn in ready:
                    self.receive(s, handlers, counts)
                if s.proc.sentinel in ready and not s.proc.is_alive():
                    while s.task is not None and s.conn.poll():  # what it sent before it died
                        if not self.receive(s, handlers, counts):
                            break
                    self.died(s, queue, handlers, counts, retries)
        return counts

    def receive(self, s: Slot, handlers: Handlers, counts: dict) -> bool:
        """Handle one message of ``s``; False when its pipe is closed (the worker died)."""
        try:
            kind, tid, body = s.conn.recv()
        except (EOFError, OSError):
            return False
        if s.task is None or tid != id(s.task):
            return True
        if kind == "emit":
            handlers.on_emit(s.task, body)
        elif kind == "done":
            task, s.task = s.task, None
            handlers.on_done(task, body)
            counts["done"] += 1
        else:
            raise RuntimeError(f"a sweep task raised in its worker (pid {s.proc.pid}):\n{body}")
        return True

    def died(self, s: Slot, queue: list, handlers: Handlers, counts: dict, retries: int):
        task, code = s.task, s.proc.exitcode
        s.conn.close()
        self.start(s)  # a fresh worker in its place
        if task is None:
            return
        reason = f"its worker process died (exit code {code}) {task.attempts + 1} times"
        if task.attempts >= retries:
            counts["lost"] += 1
            handlers.on_lost(task, reason)
            return
        again = handlers.rebuild(task)
        if again is not None:
            again.attempts = task.attempts + 1
            queue.insert(0, again)
            counts["resubmitted"] += 1

    def close(self):
        for s in self.slots:
            try:
                s.conn.send(None)
            except (OSError, ValueError):
                pass
        for s in self.slots:
            s.proc.join(timeout=10)
            if s.proc.is_alive():
                s.proc.kill()
                s.proc.join()
            s.conn.close()


# --- Dask ------------------------------------------------------------------------------------


def dask_call(fn, payload, x64):
    """A task on a Dask worker: the emitted messages are returned with the result."""
    import jax

    jax.config.update("jax_enable_x64", bool(x64))
    messages = []
    result = fn(payload, messages.append)
    return messages, result


def dask_client(address: str):
    """(client, cluster or None) for ``tcp://HOST:PORT`` (a running scheduler) or ``local:N``
    (a LocalCluster of N single-threaded worker processes, closed with the client)."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ImportError("--dask needs dask.distributed: pip install 'granjax[dask]'") from None
    if address.startswith("local:"):
        n = int(address.split(":", 1)[1])
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
        return Client(cluster), cluster
    try:
        return _client_within(Client, address, DASK_CONNECT_TIMEOUT), None
    except (OSError, TimeoutError) as e:
        raise ClusterError(f"no Dask scheduler answers at {address} within {DASK_CONNECT_TIMEOUT:g} s "
                           f"({_first_line(e)})") from None
    except Exception as e:  # noqa: BLE001 (a server there, but its handshake is not Dask's)
        raise ClusterError(f"what answers at {address} is not a Dask scheduler ({type(e).__name__}: "
                           f"{_first_line(e)[:120]})") from None


def _client_within(client_class, address: str, timeout: float):
    """``client_class(address)``, its handshake bounded too: Dask bounds the connection by
    ``timeout`` but not the scheduler's reply, which a server that accepts and stays silent
    never sends."""
    import threading

    made = {}

    def make():
        try:
            made["client"] = client_class(address, timeout=timeout)
        except BaseException as e:  # noqa: BLE001 (handed to the caller's thread)
            made["error"] = e

    worker = threading.Thread(target=make, name="dask-connect", daemon=True)
    worker.start()
    worker.join(timeout)
    if worker.is_alive():
        raise TimeoutError("it accepted the connection but sent no handshake")
    if "error" in made:
        raise made["error"]
    return made["client"]


def _first_line(error) -> str:
    text = str(error).strip().splitlines()
    return text[0] if text else type(error).__name__


def check_scheduler(address: str, timeout: Optional[float] = None):
    """Refuse (ClusterError), within about ``timeout`` seconds, a scheduler address where no Dask
    scheduler answers: nothing accepts a ``tcp://`` or ``tls://`` connection (refused at once),
    or what accepts it does not complete Dask's handshake. ``local:N`` is not checked.
    ``timeout``: default :data:`DASK_CONNECT_TIMEOUT`."""
    if address.startswith("local:"):
        return
    timeout = DASK_CONNECT_TIMEOUT if timeout is None else timeout
    _accepts(address, timeout)
    client, _ = dask_client(address)
    client.close()


def _accepts(address: str, timeout: float):
    """Refuse a ``tcp://`` or ``tls://`` address where nothing accepts a connection."""
    import socket

    m = re.fullmatch(r"(tcp|tls)://\[?([^\]/]+?)\]?:(\d+)/?", address)
    if m is None:
        if address.startswith(("tcp://", "tls://")):
            raise ClusterError(f"expected tcp://HOST:PORT, got {address!r}")
        return
    try:
        socket.create_connection((m.group(2), int(m.group(3))), timeout=timeout).close()
    except (OSError, ValueError, OverflowError) as e:
        reason = "no answer" if isinstance(e, TimeoutError) else (getattr(e, "strerror", None) or str(e))
        raise ClusterError(f"no Dask scheduler answers at {address} within {timeout:g} s ({reason})") from None


def run_dask(tasks, handlers: Handlers, address: str) -> dict:
    import jax
    from dask.distributed import as_completed

    try:
        from distributed.scheduler import KilledWorker
    except ImportError:  # pragma: no cover (older layouts)
        from distributed import KilledWorker
    client, cluster = dask_client(address)
    counts = {"done": 0, "resubmitted": 0, "lost": 0}
    x64 = bool(jax.config.jax_enable_x64)
    try:
        futures = {client.submit(dask_call, t.fn, t.payload, x64, pure=False, priority=int(min(t.cost, 2**62))): t
                   for t in tasks}
        for fut in as_completed(futures):
            t = futures[fut]
            try:
                messages, result = fut.result()
            except KilledWorker as e:
                counts["lost"] += 1
                handlers.on_lost(t, f"Dask gave it up: {e}")
                continue
            for m in messages:
                handlers.on_emit(t, m)
            handlers.on_done(t, result)
            counts["done"] += 1
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return counts
