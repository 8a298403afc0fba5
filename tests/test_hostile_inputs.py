"""Hostile input, a second round: calibrate's tables and a fit not to be trusted, wrong types and
bad parameters given to the library, a Dask scheduler that does not answer, and SIGINT or
SIGTERM while JAX compiles. Each refusal is one line, before any compute, no traceback."""
import importlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import granjax as gj
from conftest import HANG_TIMEOUT
from granjax import cli

C = importlib.import_module("granjax.calibrate")
sens = importlib.import_module("granjax.sensitivity")
schedule = importlib.import_module("granjax.schedule")

ROWS = "".join(f"{v},0.9\n" for v in range(1, C.MAX_ROWS + 2))
TABLES = [  # (file name, content, a word of the refusal)
    ("twice.csv", b"speed,e_n,speed\n1,0.9,2\n10,0.8,20\n", "more than once"),
    ("fast.csv", b"speed,e_n\n1e30,0.9\n10,0.8\n", "speeds must lie in [0.001, 100000] cm/s"),
    ("slow.csv", b"speed,e_n\n1e-300,0.9\n10,0.8\n", "speeds must lie in"),
    ("long.csv", b"speed,e_n,contact_time\n1,0.9,1e30\n10,0.8,1e-4\n", "contact times must lie in [1e-09, 1] s"),
    ("short.csv", b"speed,e_n,contact_time\n1,0.9,1e-30\n10,0.8,1e-4\n", "contact times"),
    ("e_n.csv", b"speed,e_n\n1,0.9\n10,1.5\n", "restitutions e_n"),
    ("e_t.csv", b"speed,e_n,angle,e_t\n1,0.9,30,1.5\n10,0.8,30,0.5\n", "tangential restitutions e_t"),
    ("latin1.csv", "speed,e_n\n1,0.9\n# café\n2,0.8\n".encode("latin-1"), "not UTF-8"),
    ("binary.csv", b"\x89HDF\r\n\x1a\n" + bytes(range(256)), "not a CSV table"),
    ("nul.csv", b"\x00\x00\x00\x00\n1,2\n", "NUL"),
    ("rows.csv", ("speed,e_n\n" + ROWS).encode(), f"more than {C.MAX_ROWS} rows"),
    ("empty.csv", b"", "unknown column"),
]


def _no_compute(*a, **k):
    raise AssertionError("compute started")


def _one_line(err):
    assert "Traceback" not in err and "compute started" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    return err


@pytest.mark.parametrize("name,content,needle", TABLES, ids=[t[0] for t in TABLES])
def test_a_bad_table_is_one_line_before_the_fit(tmp_path, capsys, monkeypatch, name, content, needle):
    monkeypatch.setattr(C, "calibrate", _no_compute)
    path = tmp_path / name
    path.write_bytes(content)
    assert cli.main(["calibrate", str(path)]) == 2
    err = _one_line(capsys.readouterr().err)
    assert needle in err and "--dt" not in err, err


def test_a_table_larger_than_any_table_is_refused_unread(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(C, "calibrate", _no_compute)
    path = tmp_path / "huge.csv"
    with open(path, "wb") as fh:
        fh.truncate(C.MAX_BYTES + 1)  # sparse: no disk used
    assert cli.main(["calibrate", str(path)]) == 2
    assert "MiB" in _one_line(capsys.readouterr().err)


def test_a_byte_order_mark_and_crlf_lines_are_read(tmp_path):
    path = tmp_path / "bom.csv"
    path.write_bytes("\ufeffspeed,e_n\r\n1,0.9\r\n10,0.8\r\n".encode("utf-8"))
    table = C.read_table(str(path))
    assert sorted(table) == ["e_n", "speed"]
    np.testing.assert_array_equal(table["speed"], [1.0, 10.0])


FIT = {"fit": ["gamma_n"], "values": {"gamma_n": 2795.0}, "stderr": {"gamma_n": 58480.0},
       "covariance": [[58480.0**2]], "fixed": {}, "residual_rms": 1.1, "n_values": 3, "iterations": 100,
       "converged": False, "minimiser_stopped": False, "contacts_ended": True, "radius": 1.0, "density": 2.0}


def test_doubts_name_what_is_wrong_with_a_fit():
    assert C.doubts(dict(FIT, stderr={"gamma_n": 10.0}, converged=True, minimiser_stopped=True)) == []
    words = " ".join(C.doubts(FIT))
    assert "did not converge in 100 iterations" in words and "standard error of gamma_n exceeds" in words
    assert "covariance" in " ".join(C.doubts(dict(FIT, covariance=[[float("nan")]])))
    assert "did not end" in " ".join(C.doubts(dict(FIT, contacts_ended=False)))


@pytest.mark.parametrize("extra,code", [([], 3), (["--json"], 3), (["--accept-unconverged"], 0)])
def test_a_fit_not_to_be_trusted_says_so_and_exits_3_unless_accepted(tmp_path, capsys, monkeypatch, extra, code):
    monkeypatch.setattr(C, "calibrate", lambda table, **kw: FIT)
    path = tmp_path / "t.csv"
    path.write_text("speed,e_n\n1,0.9\n10,0.8\n100,0.7\n")
    assert cli.main(["calibrate", str(path), *extra]) == code
    out, err = capsys.readouterr()
    assert "not to be trusted" in _one_line(err) and "exceeds its value" in err
    assert ("accepted" in err) == (code == 0) and "--accept-unconverged" in err
    if "--json" in extra:
        assert json.loads(out)["converged"] is False
    else:
        assert "NOT TO BE TRUSTED" in out


def test_calibrate_refuses_a_table_past_max_hours(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(C, "calibrate", _no_compute)
    path = tmp_path / "t.csv"
    path.write_text("speed,e_n\n1,0.9\n10,0.8\n100,0.7\n")
    assert cli.main(["calibrate", str(path), "--max-hours", "1e-9"]) == 2
    assert "--max-hours" in _one_line(capsys.readouterr().err)


@pytest.mark.parametrize("kw", [dict(n_grains=True), dict(n_grains=2.5), dict(seed="a"), dict(seed=-1),
                                dict(seed=True), dict(radius_range=5), dict(frequency=True),
                                dict(variant=["literal"])], ids=str)
def test_wrong_types_to_paper_scene_are_a_scene_error(kw):
    with pytest.raises(gj.SceneError):
        gj.paper_scene(**{"n_grains": 30, **kw})


@pytest.mark.parametrize("name,value", [("gamma_n", np.nan), ("gamma_n", -1.0), ("modulus", -1.0),
                                        ("modulus", np.inf), ("mu", -0.5), ("dt", 0.0)])
def test_a_bad_parameter_set_after_the_scene_is_refused_before_the_run(name, value):
    scene = gj.paper_scene(n_grains=30, frequency=40, velocity=300)
    bad = scene.replace(params=scene.params.replace(**{name: np.float32(value)}))
    with pytest.raises(gj.SceneError, match="refused before the run") as e:
        gj.run(bad, cycles=0.5)
    assert "dt (or" not in str(e.value)  # not the time-step advice of a run that went unstable


def test_the_library_refuses_bad_values_of_sensitivity_and_calibration_parameters():
    with pytest.raises(gj.SceneError, match="positive"):
        sens.check_value("box_side", -100.0)
    assert sens.check_value("gamma_n", 0) == 0.0
    with pytest.raises(gj.SceneError, match="a number"):
        sens.check_value("mu", True)
    table = {"speed": np.array([1.0, 10.0, 100.0]), "e_n": np.array([0.9, 0.8, 0.7])}
    for start in ({"gamma_n": np.nan}, {"gamma_n": -5.0}, {"colour": 1.0}):
        with pytest.raises(gj.SceneError, match="start"):
            C.calibrate(table, fit=("gamma_n",), start=start)


def _server(reply: bytes):
    """A 127.0.0.1 server that accepts, sends ``reply`` (b"": nothing) and holds the connection."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    held = []

    def serve():
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            held.append(conn)
            if reply:
                conn.sendall(reply)

    threading.Thread(target=serve, daemon=True).start()
    return srv, held


@pytest.mark.parametrize("reply,needle", [(b"", "sent no handshake"),
                                          (b"HTTP/1.1 400 Bad Request\r\n\r\n" * 4, "not a Dask scheduler")])
def test_a_dask_address_where_no_scheduler_answers_is_one_line_in_bounded_time(tmp_path, capsys, monkeypatch,
                                                                               reply, needle):
    import dask.distributed  # noqa: F401  ([dev] brings it: missing is a failure, not a skip)
    monkeypatch.setattr(schedule, "DASK_CONNECT_TIMEOUT", 1.0)
    srv, held = _server(reply)
    try:
        port = srv.getsockname()[1]
        code = cli.main(["sweep", "--frequencies", "40", "--velocities", "300", "--grains", "30", "--no-progress",
                         "--dask", f"tcp://127.0.0.1:{port}", "--out", str(tmp_path / "s.h5")])
    finally:
        srv.close()
        for conn in held:
            conn.close()
    assert code == 2
    assert needle in _one_line(capsys.readouterr().err)
    assert not os.listdir(tmp_path)


def test_an_interrupted_sweep_says_what_its_store_holds(tmp_path):
    from granjax.cli.sweep import _stored_so_far
    from test_hostile import _store

    assert "nothing written" in _stored_so_far(str(tmp_path / "none.h5"))
    _store(tmp_path / "s.h5")
    assert "2 points are stored" in _stored_so_far(str(tmp_path / "s.h5"))


WATCHED = """
import multiprocessing, os, signal, sys, time
from granjax.cli import Interrupts
if __name__ == "__main__":
    with Interrupts("sweep") as guard:
        guard.note = lambda: "; the note"
        child = multiprocessing.get_context("spawn").Process(target=time.sleep, args=(600,))
        child.start()
        print(child.pid, flush=True)
        os.kill(os.getpid(), getattr(signal, sys.argv[1]))
        time.sleep(600)
"""


@pytest.mark.parametrize("name,code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_ends_the_command_with_its_line_its_code_and_its_workers(tmp_path, name, code):
    script = tmp_path / "watched.py"
    script.write_text(WATCHED)
    p = subprocess.run([sys.executable, str(script), name], capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert p.returncode == code, p.stderr
    how = "" if name == "SIGINT" else " (SIGTERM)"
    assert p.stderr.strip() == f"granjax sweep: interrupted{how}; the note"
    child = int(p.stdout.split()[0])
    deadline = time.time() + 60
    while _running(child) and time.time() < deadline:
        time.sleep(0.05)
    assert not _running(child), "the worker outlived the command"


def _running(pid) -> bool:
    """Whether process ``pid`` runs (a zombie, dead and not yet reaped by init, does not)."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            return "\nState:\tZ" not in fh.read()
    except FileNotFoundError:
        return False


# When to signal a small run: as JAX_LOG_COMPILES names a compilation starting (the first
# state's; the cycle's chunk, the longest), and how long after. Before, a SIGINT inside the
# chunk's compilation printed "interrupted" and then segfaulted as the interpreter finalised.
SIGNAL_AT = (("initial_state", 0.0, signal.SIGINT), ("record_chunk", 1.5, signal.SIGINT),
             ("record_chunk", 0.5, signal.SIGTERM))


def _compiling_env() -> dict:
    """JAX_LOG_COMPILES on and no compilation cache (tests/conftest.py): the run compiles for
    real, so the signal lands inside a compilation, not after a cache read of milliseconds."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    return dict(env, JAX_LOG_COMPILES="1")


@pytest.mark.slow
def test_sigint_or_sigterm_while_jax_compiles_is_one_line_and_exit_130_or_143(tmp_path):
    for k, (target, delay, sig) in enumerate(SIGNAL_AT):
        out = tmp_path / f"r{k}.h5"
        p = subprocess.Popen([sys.executable, "-m", "granjax", "run", "--grains", "30", "--frequency", "40",
                              "--velocity", "300", "--cycles", "1", "--no-progress", "--out", str(out)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=_compiling_env())
        for line in p.stderr:
            if line.startswith(f"Compiling jit({target})"):
                break
        else:
            pytest.fail(f"the run ended before it compiled {target}: exit {p.wait()}")
        time.sleep(delay)
        p.send_signal(sig)
        rest = p.stderr.read()
        assert p.wait(timeout=HANG_TIMEOUT) == 128 + sig, rest
        lines = [ln for ln in rest.splitlines() if not ln.startswith(("Compiling", "Finished"))]
        assert lines[-1:] == ["granjax run: interrupted" + ("" if sig == signal.SIGINT else " (SIGTERM)")], rest
        assert "Traceback" not in rest and "Exception ignored" not in rest, rest
        assert not out.exists()
