"""``granjax design --cavity``: a tiny design end to end (its JSON, its store read back, the
confirmation of an unmoved optimum against itself exactly 1), a resume of another design
refused naming the options, and every refusal one line, exit 2, before any compute (the
engine patched to fail the test if reached), nothing written; the store's writer lock."""
import json
import os

import pytest

from granjax import cavity_design, cli, files, io

CAVITY = ["design", "--cavity", "1.5,1", "--grains", "8", "--soften", "1000", "--steps-per-contact", "12",
          "--seeds", "2", "--settle", "1", "--average", "1", "--max-iterations", "1", "--confirm-seeds", "2"]
DRIVE = ["--frequency", "40", "--gamma", "3"]
TINY = CAVITY + DRIVE + ["--params", "length", "--bounds", "length=1.25:2"]


def _changed(argv, changes: dict) -> list:
    """``argv`` with the values of some options replaced (or the options added)."""
    out = list(argv)
    for option, value in changes.items():
        if option in out:
            out[out.index(option) + 1] = value
        else:
            out += [option, value]
    return out


def _files(root):
    return sorted(os.path.relpath(os.path.join(d, n), root) for d, _, names in os.walk(root) for n in names)


@pytest.fixture
def no_compute(monkeypatch):
    """The engine, patched to fail a test that reaches it."""
    def forbidden(*a, **k):
        raise AssertionError("a refusal reached the engine")

    monkeypatch.setattr(cavity_design, "run_scenes", forbidden)


@pytest.mark.slow  # an end-to-end form of what the fast lane checks in smaller tests
def test_a_tiny_cavity_design_end_to_end_and_its_store(tmp_path, capsys):
    out = tmp_path / "d.h5"
    assert cli.main(TINY + ["--out", str(out), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["params"] == ["length"] and r["objective"] == "specific_damping"
    assert len(r["path"]) == 1 and r["path"][0]["theta"] == {"length": 1.5}
    assert r["stopped_because"].startswith("iteration limit 1") and r["converged"] is False
    assert r["optimum"] == {"length": 1.5} and r["optimum_objective"] > 0
    c = r["confirmation"]
    assert c["seeds"] == [10000, 10001] and c["baseline"] == c["optimum"] == {"length": 1.5}
    # the optimum is the start: both designs of a fresh seed are the same run, the gain exactly 1
    assert c["gain"] == 1.0 and c["gain_stderr"] == 0.0 and c["baseline_objective"] > 0
    stored = io.read_design(out)
    assert len(stored["rows"]) == 1 and stored["names"] == ("length",)
    assert list(stored["lower"]) == [1.25] and list(stored["upper"]) == [2.0]
    assert json.loads(stored["attrs"]["confirmation"]) == c
    assert stored["attrs"]["stopped_because"] == r["stopped_because"]
    problem = json.loads(stored["attrs"]["problem"])
    assert problem["base"]["n_grains"] == 8 and problem["base"]["gamma"] == 3.0 and problem["seeds"] == [0, 1]
    assert _files(tmp_path) == ["d.h5"]  # the lock's sidecar gone
    # a resume of another design: refused before compute, naming the options, the store untouched
    before = out.read_bytes()
    for change, words in (
            ({"--seeds": "3"}, "--seeds 0,1 there, 0,1,2 here"),
            ({"--grains": "9"}, "--grains 8 there, 9 here"),
            ({"--settle": "2"}, "--settle 1 there, 2 here"),
            ({"--bounds": "length=1.2:2"}, "--bounds"),
            ({"--objective": "loss_factor"}, "--objective specific_damping there, loss_factor here")):
        assert cli.main(_changed(TINY, change) + ["--out", str(out), "--resume"]) == 2, change
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], (change, err)
    band = [a for a in TINY if a not in DRIVE] + ["--band", "40:3:1,40:6:1"]
    assert cli.main(band + ["--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--band none there, 40:3:1,40:6:1 here" in err[0], err
    assert out.read_bytes() == before and _files(tmp_path) == ["d.h5"]


BAND_FREE = CAVITY + ["--params", "length", "--bounds", "length=1.25:2"]
REFUSALS = [  # (the arguments, a word of the one line)
    (TINY + ["--objective", "mass"], "--objective: one of specific_damping"),
    (TINY + ["--objective", "damping_per_mass"], "--objective"),
    (CAVITY + DRIVE + ["--params", "length,depth"], "--params"),
    (CAVITY + DRIVE + ["--params", "length,length"], "--params"),
    (CAVITY + DRIVE + ["--params", "length", "--bounds", "length=1.6:2"], "lies outside"),
    (CAVITY + DRIVE + ["--params", "length", "--bounds", "length=2:1.25"], "0 < lower < upper"),
    (CAVITY + DRIVE + ["--params", "length", "--bounds", "length=1.5:1.5"], "0 < lower < upper"),
    (CAVITY + DRIVE + ["--params", "length", "--bounds", "width=0.5:1"], "--bounds"),
    (CAVITY + DRIVE + ["--params", "length", "--bounds", "length=1:x"], "finite"),
    (CAVITY + DRIVE + ["--params", "length", "--start", "length=3", "--bounds", "length=1:2"], "the start 3"),
    (BAND_FREE + ["--band", "40:3:0,40:6:0"], "at least one weight must be positive"),
    (BAND_FREE + ["--band", "40:3:-1,40:6:1"], ">= 0"),
    (BAND_FREE + ["--band", "40:3:inf"], "finite"),
    (BAND_FREE + ["--band", "40:3:nan"], "finite"),
    (BAND_FREE + ["--band", "40:3"], "F:GAMMA:WEIGHT"),
    (BAND_FREE + ["--band", "40:3:1,"], "F:GAMMA:WEIGHT"),
    (BAND_FREE + ["--band", "40:x:1"], "finite"),
    (BAND_FREE + ["--band", "0:3:1"], "0 < F"),
    (TINY + ["--band", "40:3:1"], "does nothing with --band"),
    (BAND_FREE, "needs its drive"),
    (["design", "--cavity", "0.3,0.3", "--grains", "8"] + DRIVE, "cannot be made"),
    (CAVITY + DRIVE + ["--params", "grain_radius", "--bounds", "grain_radius=0.1:0.3"],
     "--bounds, widened by the central differences' steps, reach a cavity that cannot be made (grain_radius 0.33)"),
    ([a for a in CAVITY if a not in ("--grains", "8")] + DRIVE + ["--fill-fraction", "0.3", "--params",
                                                                 "fill_fraction", "--bounds", "fill_fraction=0.2:0.7"],
     "--bounds, widened"),
    (CAVITY + DRIVE + ["--params", "fill_fraction"], "--start fill_fraction="),
    (CAVITY + DRIVE + ["--params", "mass_ratio", "--start", "mass_ratio=0.1"], "--structure-mass"),
    (TINY + ["--spinup", "2"], "paper's box"),
    (TINY + ["--plot", "d.png"], "paper's box"),
    (_changed(TINY, {"--seeds": "1"}), "--seeds"),
    (TINY + ["--max-hours", "1e-9"], "--max-hours"),
    (TINY + ["--axis", "x", "--open-top"], "--open-top"),
    (["design", "--gamma", "3"], "for a cavity"),
    (["design", "--band", "40:3:1"], "for a cavity"),
]


@pytest.mark.parametrize("argv, words", REFUSALS, ids=[" ".join(a[-4:]) for a, _ in REFUSALS])
def test_a_refusal_is_one_line_before_compute_and_writes_nothing(argv, words, tmp_path, monkeypatch, capsys,
                                                                  no_compute):
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv + ["--out", "d.h5"]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and words in err[0] and err[0].startswith("granjax design"), err
    assert captured.out == "" and _files(tmp_path) == []


def test_a_store_of_the_papers_box_or_held_by_another_writer_is_refused(tmp_path, capsys, no_compute):
    paper = tmp_path / "paper.h5"
    row = {k: 0.0 for k in io.DESIGN_PATH_KEYS}
    io.write_design(paper, names=("box_side",), lower=[80.0], upper=[120.0], rows=[row], optimiser=[],
                    attrs={"problem": json.dumps({"params": ["box_side"], "frequency": 20.0})})
    before = paper.read_bytes()
    assert cli.main(TINY + ["--out", str(paper), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a design of the paper's box, not of a cavity" in err[0], err
    assert cli.main(TINY + ["--out", str(paper)]) == 2  # exists, no --resume
    assert "--resume" in capsys.readouterr().err and paper.read_bytes() == before
    out = tmp_path / "held.h5"
    lock = files.StoreLock(out).acquire()
    try:
        assert cli.main(TINY + ["--out", str(out)]) == 2
        assert "being written by another granjax process" in capsys.readouterr().err
        base = dict(frequency=40.0, gamma=3.0, length=1.5, width=1.0, n_grains=8, soften=1000.0)
        with pytest.raises(files.FileError, match="being written"):  # the library takes the same lock
            cavity_design.design_cavity(base, ["length"], {"length": (1.25, 2.0)}, store=str(out))
    finally:
        lock.release()
    assert not out.exists()


# --- granjax sweep --cavity ------------------------------------------------------------------

SWEEP = ["sweep", "--cavity", "1.5,1", "--grains", "8", "--soften", "1000", "--steps-per-contact", "12",
         "--frequencies", "50", "--gammas", "1.5,3", "--seeds", "2", "--cycles", "1", "--discard", "1",
         "--workers", "1", "--no-progress"]


@pytest.mark.slow  # an end-to-end form of what the fast lane checks in smaller tests
def test_a_cavity_sweep_stores_ok_points_with_the_damper_columns_plots_and_resumes_only_itself(tmp_path, capsys):
    import math

    import granjax
    from granjax import sweep as sw

    out, png = tmp_path / "c.h5", tmp_path / "c.png"
    assert cli.main(SWEEP + ["--out", str(out), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["ok"] == 4 and printed["failed"] == 0
    store = sw.read_store(out)
    assert store.spec.cavity_options()["length"] == 1.5 and store.spec.n_grains == 8
    assert sorted(r["seed"] for r in store.records) == [0, 0, 1, 1]
    for r in store.records:
        assert r["status"] == "ok" and math.isfinite(r["c_eff_per_mass"]), r
    assert sorted(round(r["gamma"], 9) for r in store.records) == [1.5, 1.5, 3.0, 3.0]
    # the point is the cavity's: container_response of the same scene run here gives its c_eff / M
    first = store.records[0]
    scene = granjax.cavity_scene(50.0, velocity=first["velocity"], length=1.5, width=1.0, n_grains=8, soften=1000.0,
                                 steps_per_contact=12.0, seed=int(first["seed"]), dtype="float32")
    expected = granjax.container_response(granjax.run(scene, cycles=2), discard_cycles=1, cycles=1)
    assert first["c_eff_per_mass"] == pytest.approx(expected.c_eff_per_mass, rel=1e-4)
    assert cli.main(["plot", "damper", str(out), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    before = out.read_bytes()
    capsys.readouterr()
    for change in ({"--grains": "9"}, {"--soften": "100"}, {"--material": "glass"}, {"--axis": "y"}):
        assert cli.main(_changed(SWEEP, change) + ["--out", str(out), "--resume"]) == 2, change
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "another configuration" in err[0], (change, err)
    assert out.read_bytes() == before
    assert cli.main(SWEEP + ["--out", str(out), "--resume"]) == 0  # the same options: nothing left to run
    assert "4 points done" in capsys.readouterr().out


def test_a_paper_sweeps_spec_is_spelled_as_before_the_cavity():
    """A spec without a cavity is the JSON the stores written before it hold (so they resume)."""
    from granjax.sweep_spec import SweepSpec, cavity_json, grid_spec

    assert grid_spec([20.0, 40.0], [300.0], seeds=(0, 1), n_grains=40).to_json() == (
        '{"average": 30, "discard": 30, "dtype": "float32", "field_cells": 20, "frequencies": [20.0, 40.0], '
        '"n_grains": 40, "protocol": "fast", "seed": 0, "seeds": [0, 1], "variant": "literal", '
        '"velocities": [300.0, 300.0]}')
    cavity = SweepSpec((50.0,), (5.0,), cavity=cavity_json({"length": 1.5, "radius_range": (0.1, 0.15),
                                                            "fill_fraction": None}))
    assert json.loads(cavity.to_json())["cavity"] == '{"length": 1.5, "radius_range": [0.1, 0.15]}'


SWEEP_REFUSALS = [
    (_changed(SWEEP, {"--protocol": "slow"}), "fast cooling"),
    (["sweep", "--cavity", "1.5,1", "--grains", "8", "--grid", "0.01:0.02:2,40:80:2"], "--grid"),
    (_changed(SWEEP, {"--variant": "smooth_walls"}), "--variant"),
    (_changed(SWEEP, {"--cavity": "0.3,0.3"}), "--grains asks for 8 grains"),
    (SWEEP + ["--velocities", "10"], "either --velocities or --gammas"),
    ([a for a in SWEEP if a not in ("--grains", "8")], "needs its fill"),
    (["sweep", "--frequencies", "50", "--gammas", "3", "--soften", "10"], "--soften is for a cavity"),
]


@pytest.mark.parametrize("argv, words", SWEEP_REFUSALS, ids=[w for _, w in SWEEP_REFUSALS])
def test_a_cavity_sweep_refusal_is_one_line_and_writes_nothing(argv, words, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv + ["--out", "s.h5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0] and err[0].startswith("granjax sweep"), err
    assert _files(tmp_path) == []
