"""What the container feels, where users look: ``granjax run --json``'s damper block against
granjax.container_response of the same run in Python; the cavity options' refusals (one line,
exit 2, before any compute, nothing written); the sweep store's damper columns, ``granjax
sweep --json`` and ``granjax plot damper``; a store written before those columns."""
import json
import math
import os

import h5py
import numpy as np
import pytest

import granjax
from granjax import cli, files, io
from granjax import sweep as sw
from granjax.constants import DAMPER_FIELDS

CAVITY_RUN = ["run", "--cavity", "2,1", "--axis", "y", "--gamma", "3", "--grains", "12", "--soften", "1000",
              "--frequency", "30", "--cycles", "2", "--no-progress", "--json"]


def _files(root):
    return sorted(os.path.relpath(os.path.join(d, n), root) for d, _, names in os.walk(root) for n in names)


@pytest.mark.slow  # an end-to-end form of what the fast lane checks in smaller tests
def test_the_run_json_damper_block_is_container_response_of_the_same_run(tmp_path, capsys):
    out = tmp_path / "r.h5"
    assert cli.main(CAVITY_RUN + ["--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    scene = granjax.cavity_scene(30.0, gamma=3.0, length=2.0, width=1.0, axis="y", n_grains=12, soften=1000.0,
                                 seed=0, dtype="float32")
    expected = granjax.container_response(granjax.run(scene, cycles=2)).as_dict()
    block = printed["damper"]
    assert set(block) == set(expected)
    for k, v in expected.items():
        if isinstance(v, str):
            assert block[k] == v, k
        else:
            assert block[k] == pytest.approx(v, rel=1e-12, abs=0.0, nan_ok=True), k
    assert block["axis"] == "y" and block["cycles"] == 2.0 and block["gamma"] == pytest.approx(3.0, rel=1e-6)
    # two routes to the power the container gives the grains: the force's first harmonic
    # (F_c A omega / 2) and the walls' work in the energy ledger
    assert block["power"] == pytest.approx(printed["wall_power"], rel=1e-4)
    assert io.read_run(out)["summary"]["damper"] == block  # the run file's summary holds it too


def test_the_paper_scene_has_a_damper_block_and_a_fraction_of_a_cycle_none(tmp_path, capsys):
    base = ["run", "--grains", "30", "--frequency", "40", "--velocity", "300", "--no-progress", "--json"]
    assert cli.main(base + ["--cycles", "1", "--out", str(tmp_path / "a.h5")]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["damper"]["axis"] == "x" and s["damper"]["cycles"] == 1.0
    assert s["damper"]["grain_mass"] > 0 and math.isfinite(s["damper"]["mass_ratio"])
    assert cli.main(base + ["--cycles", "0.5", "--out", str(tmp_path / "b.h5")]) == 0
    assert json.loads(capsys.readouterr().out)["damper"] is None


REFUSALS = [  # (the arguments after "run", a word of the one line)
    ("--axis y", "--cavity"),
    ("--open-top", "--cavity"),
    ("--material glass", "--cavity"),
    ("--soften 10", "--cavity"),
    ("--fill-fraction 0.3", "--cavity"),
    ("--mass-ratio 0.1", "--cavity"),
    ("--structure-mass 100", "--cavity"),
    ("--radii 0.1,0.2", "--cavity"),
    ("--cavity 2,1 --axis z --grains 5", "--axis"),
    ("--cavity 2,1", "--fill-fraction"),
    ("--cavity 2,1 --grains 5 --fill-fraction 0.2", "not allowed"),
    ("--cavity 2,1 --fill-fraction 0.6", "at most 0.55"),
    ("--cavity 2,1 --mass-ratio 0.1", "--structure-mass"),
    ("--cavity 2,1 --grains 3 --structure-mass 100", "--mass-ratio"),
    ("--cavity 2,1 --mass-ratio 100 --structure-mass 1", "at most 55%"),
    ("--cavity 2,1 --grains 200", "at most 55%"),
    ("--cavity 0.2,0.2 --grains 3", "--grains"),
    ("--cavity 2,0.25 --grains 1 --radii 0.15,0.15", "does not fit"),
    ("--cavity 2,1 --grains 3 --open-top", "--axis y"),
    ("--cavity 2,1 --grains 3 --radii 0.2,0.1", "LO <= HI"),
    ("--cavity 2,1 --grains 3 --radii 0,0.1", "--radii"),
    ("--cavity 2 --grains 3", "two numbers"),
    ("--cavity 2000,1 --grains 3", "at most 1000"),
    ("--cavity 2,1 --grains 3 --soften 1e9", "--soften"),
    ("--cavity 2,1 --grains 3 --protocol fast", "--protocol"),
    ("--gamma 3 --velocity 300", "not allowed"),
    ("--gamma 1e9", "--gamma"),
    ("--cavity 2,1 --grains 3 --gamma 1e9", "--gamma"),
]


@pytest.fixture
def no_compute(tmp_path, monkeypatch):
    """A folder to run in, and the run made to fail if it starts."""
    monkeypatch.chdir(tmp_path)

    def refuse(*a, **k):
        raise AssertionError("compute started")

    monkeypatch.setattr(granjax, "run", refuse)
    return tmp_path


@pytest.mark.parametrize("argv,needle", REFUSALS, ids=[r[0] for r in REFUSALS])
def test_each_cavity_refusal_is_one_line_before_compute_and_writes_nothing(no_compute, capsys, argv, needle):
    assert cli.main(["run", *argv.split(), "--cycles", "1", "--no-progress", "--out", "x.h5"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "compute started" not in err
    assert len(err.strip().splitlines()) == 1, err
    assert needle in err, err
    assert _files(no_compute) == []


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """A tiny two-seed sweep through the command line: (its store, the points --json printed)."""
    folder = tmp_path_factory.mktemp("sweep")
    path = folder / "s.h5"
    argv = ["sweep", "--frequencies", "40", "--velocities", "200,400", "--cycles", "1", "--discard", "1",
            "--grains", "30", "--seeds", "2", "--workers", "1", "--no-progress", "--json", "--out", str(path)]
    import contextlib
    import io as text_io

    buffer = text_io.StringIO()
    with contextlib.redirect_stdout(buffer):
        assert cli.main(argv) == 0
    return path, json.loads(buffer.getvalue())["points"]


def test_the_sweep_store_and_its_json_hold_the_damper_measures(swept):
    path, points = swept
    cols = sw.columns(sw.read_store(path), per_seed=True)
    assert len(points) == 4 and all(p["status"] == "ok" for p in points)
    for k in DAMPER_FIELDS:
        assert k in cols and k in points[0], k
        assert np.allclose(cols[k].astype(float), [p[k] for p in points], equal_nan=True), k
    assert np.all(np.isfinite(cols["mass_ratio"])) and np.all(cols["grain_mass"] > 0)
    # the force's harmonic against the walls' work over the same window (two ledger entries)
    assert np.allclose(cols["damper_power"], cols["wall_power"], rtol=1e-4, atol=1e-6 * np.max(cols["wall_power"]))
    means = sw.columns(sw.read_store(path))
    assert len(means["frequency"]) == 2 and np.all(np.isfinite(means["mass_ratio_stderr"]))


def test_plot_damper_writes_a_png(swept, tmp_path):
    path, _ = swept
    out = tmp_path / "damper.png"
    assert cli.main(["plot", "damper", str(path), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 1000


def test_a_store_written_before_the_damper_columns_reads_them_as_nan(swept, tmp_path, capsys):
    old = tmp_path / "old.h5"
    old.write_bytes(swept[0].read_bytes())
    with h5py.File(old, "a") as f:
        for k in DAMPER_FIELDS:
            del f["points"][k]
    files.seal(old)  # a sound store of a granjax that kept no damper columns
    cols = sw.columns(sw.read_store(old))
    assert all(np.all(np.isnan(cols[k].astype(float))) for k in DAMPER_FIELDS)
    assert np.all(np.isfinite(cols["damping"]))
    assert cli.main(["plot", "damping", str(old), "--out", str(tmp_path / "b.png")]) == 0
    capsys.readouterr()
    assert cli.main(["plot", "damper", str(old), "--out", str(tmp_path / "d.png")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "no damper measures" in err
    assert not (tmp_path / "d.png").exists()
