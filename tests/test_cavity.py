"""The engineer's scene (granjax.cavity_scene) and its design (granjax.cavity_design): the
geometry and drive it builds, the refusals before any compute, and the design's plumbing on a
tiny bed (the optimum itself is proved against brute force by experiments/design_gap.py)."""
import math

import numpy as np
import pytest

import granjax as gj
from granjax.cavity_design import (Ensemble, LoopOptions, Runner, cavity_estimator, design_cavity, member_options,
                                   scan)

TINY = dict(frequency=40.0, gamma=3.0, length=1.5, width=1.0, axis="x", n_grains=8, soften=1000.0,
            steps_per_contact=12, dtype="float64")


def test_a_vertical_cavity_is_driven_along_gravity_and_spans_its_length_along_y():
    s = gj.cavity_scene(30.0, gamma=2.0, length=3.0, width=1.5, axis="y", n_grains=10, soften=1000.0)
    p = s.params
    assert np.asarray(p.drive_axis).tolist() == [0.0, 1.0]
    assert float(p.box_side) == 1.5 and float(p.box_height) == 3.0
    assert float(p.amplitude) * (2 * math.pi * 30.0) ** 2 / 981.0 == pytest.approx(2.0)
    steel = gj.MATERIALS["steel"]
    assert np.allclose(np.asarray(p.mass, np.float64), 4 / 3 * math.pi * steel.density * np.asarray(p.radius, np.float64) ** 3,
                       rtol=1e-6)
    assert s.config.walls is False and s.config.backstop and s.config.lid
    # at rest in the lab at t = 0, when the container moves at +A omega along y
    assert np.allclose(s.velocity[:, 1], -float(p.amplitude) * 2 * math.pi * 30.0) and np.all(s.velocity[:, 0] == 0)


def test_an_open_top_leaves_room_above_and_the_step_has_no_lid():
    s = gj.cavity_scene(30.0, gamma=5.0, length=2.0, width=2.0, axis="y", lid=False, n_grains=10, soften=1000.0)
    assert not s.config.lid and s.config.headroom >= 3.0
    result = gj.run(s, cycles=1)
    assert result.records["max_overlap"][-1] < 0.2


def test_the_paper_scene_keeps_its_square_and_its_drive_along_x():
    s = gj.paper_scene(20.0, 600.0, n_grains=30, box_side=30.0)
    assert float(s.params.box_height) == float(s.params.box_side) == 30.0
    assert np.asarray(s.params.drive_axis).tolist() == [1.0, 0.0] and s.config.lid and s.config.headroom == 1.0


@pytest.mark.parametrize("options, words", [
    (dict(length=0.2, width=0.2, n_grains=5), "fill"),
    (dict(fill_fraction=0.8), "fill"),
    (dict(mass_ratio=0.1), "structure_mass"),
    (dict(axis="z"), "axis"),
    (dict(n_grains=5, fill_fraction=0.2), "exactly one"),
    (dict(velocity=10.0), "exactly one of velocity, amplitude or gamma"),
    (dict(material="lead"), "material"),
    (dict(radius_range=(0.2, 0.1)), "radius range"),
    (dict(length=-1.0), "length"),
])
def test_bad_cavities_are_refused_in_one_line_before_any_compute(options, words):
    given = {**dict(frequency=30.0, gamma=2.0, length=2.0, width=1.0, n_grains=10), **options}
    if "fill_fraction" in options or "mass_ratio" in options:
        given.pop("n_grains")
        given.update({k: v for k, v in options.items()})
    with pytest.raises(gj.SceneError) as err:
        gj.cavity_scene(**given)
    message = str(err.value)
    assert "\n" not in message and words in message


def test_rough_walls_line_only_the_closed_square():
    with pytest.raises(gj.SceneError, match="rough walls"):
        gj.make_scene([[1.0, 1.0]], [0.5], box_side=4.0, height=2.0, walls=True)


def test_the_length_parameter_follows_the_drive_axis():
    horizontal = gj.cavity_scene(**TINY, seed=0)
    vertical = gj.cavity_scene(**{**TINY, "axis": "y", "length": 1.5, "width": 1.0}, seed=0)
    from granjax.build import with_parameter
    from granjax.sensitivity import parameter_value

    assert parameter_value(horizontal, "length") == 1.5 and parameter_value(vertical, "length") == 1.5
    longer = with_parameter(vertical, "length", 1.8)
    assert float(longer.params.box_height) == pytest.approx(1.8) and float(longer.params.box_side) == 1.0
    assert np.allclose(longer.position[:, 1], vertical.position[:, 1] * 1.2)


def test_ensembles_and_bounds_are_checked_before_any_compute():
    with pytest.raises(gj.SceneError, match="2 distinct"):
        Ensemble(seeds=(3, 3), settle=1, average=1)
    with pytest.raises(gj.SceneError, match="average"):
        Ensemble(seeds=2, settle=1, average=0)
    with pytest.raises(gj.SceneError, match="outside"):
        design_cavity(TINY, ["length"], {"length": (2.0, 3.0)}, ensemble=Ensemble(2, 1, 1))
    with pytest.raises(gj.SceneError, match="weights"):
        design_cavity(TINY, ["length"], {"length": (1.0, 2.0)}, ensemble=Ensemble(2, 1, 1),
                      band=[{"frequency": 40.0, "gamma": 2.0, "weight": 0.0}])
    with pytest.raises(gj.SceneError, match="unknown design parameter"):
        member_options(TINY, {"colour": 1.0})


def test_the_estimator_is_the_central_difference_of_the_scan_seed_by_seed():
    """The estimator's gradient is (f(L + h) - f(L - h)) / 2h of the same members a scan runs
    (same seeds, same recipe): two routes to one number."""
    ensemble = Ensemble((0, 1), settle=1, average=1)
    runner = Runner()
    e = cavity_estimator(TINY, ["length"], "specific_damping", ensemble, runner=runner)({"length": 1.5})
    rows = scan(TINY, "length", [1.65, 1.35, 1.5], "specific_damping", ensemble)
    per_seed = (np.array(rows[0]["per_seed"]) - np.array(rows[1]["per_seed"])) / 0.3
    assert e["gradient"][0] == pytest.approx(per_seed.mean(), rel=1e-9)
    assert e["objective"] == pytest.approx(rows[2]["objective"], rel=1e-9)
    members = [gj.cavity_scene(**{**TINY, "length": L}, seed=s) for L in (1.5, 1.65, 1.35) for s in (0, 1)]
    assert len({m.steps_per_cycle for m in members}) == 1  # one time step: one batch
    assert runner.particle_steps == sum(m.n_grains * m.steps_per_cycle * 2 for m in members)


@pytest.mark.slow
def test_the_damper_design_notebook_runs_at_a_tiny_size(tmp_path):
    """notebooks/damper_design.ipynb executes top to bottom on a tiny problem: a scan, a loop
    that reports why it stopped, a confirmation and one figure; committed without outputs."""
    import os

    import nbclient
    import nbformat

    from conftest import HANG_TIMEOUT

    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "notebooks",
                        "damper_design.ipynb")
    nb = nbformat.read(path, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(not c.outputs and c.execution_count is None for c in code), "commit the notebook without outputs"
    params = [c for c in code if "parameters" in c.metadata.get("tags", [])]
    assert len(params) == 1
    params[0].source = ("BASE = dict(frequency=40.0, gamma=3.0, width=1.0, axis='x', n_grains=8, soften=1000.0,\n"
                        "            steps_per_contact=12, dtype='float64')\n"
                        "LENGTHS = [1.3, 1.6, 1.9]\nSTART = 1.8\nSEEDS = 2\nSETTLE, AVERAGE = 1, 1\nMAX_ITERATIONS = 2\n")
    nbclient.NotebookClient(nb, timeout=HANG_TIMEOUT, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    text = "".join(o.get("text", "") for c in code for o in c.outputs if o.output_type == "stream")
    assert "8 grains" in text and "stopped because" in text and "gain" in text and text.count("length 1.") >= 3
    images = [o for c in code for o in c.outputs if o.output_type == "display_data" and "image/png" in o.data]
    assert len(images) == 1


def test_a_design_store_resumed_with_another_problem_is_refused_before_any_compute(tmp_path):
    """The store holds the whole problem: a resume with other seeds, cycles, objective, bounds
    or band is refused naming what differs; the same problem resumes from the store."""
    store = str(tmp_path / "d.h5")
    ensemble = Ensemble((0, 1), settle=1, average=1)
    first = design_cavity(TINY, ["length"], {"length": (1.3, 1.8)}, ensemble=ensemble, store=store,
                          loop=LoopOptions(max_iterations=1))
    again = design_cavity(TINY, ["length"], {"length": (1.3, 1.8)}, ensemble=ensemble, store=store,
                          loop=LoopOptions(max_iterations=1))
    assert again["path"][0]["objective"] == first["path"][0]["objective"] and again["particle_steps"] == 0
    for change, word in [(dict(ensemble=Ensemble((0, 2), 1, 1)), "seeds"),
                         (dict(ensemble=Ensemble((0, 1), 2, 1)), "settle"),
                         (dict(objective="power"), "objective"),
                         (dict(bounds={"length": (1.2, 1.8)}), "lower"),
                         (dict(band=[{"frequency": 40.0, "gamma": 3.0, "weight": 1.0}]), "band")]:
        options = {**dict(ensemble=ensemble, bounds={"length": (1.3, 1.8)}, store=store,
                          loop=LoopOptions(max_iterations=1)), **change}
        bounds = options.pop("bounds")
        with pytest.raises(gj.SceneError, match=word) as err:
            design_cavity(TINY, ["length"], bounds, **options)
        assert "\n" not in str(err.value)
