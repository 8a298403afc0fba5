"""Rough walls: layout, the frame, and no escape at the paper's strongest drive."""
import numpy as np
import pytest

import granjax as gj
from granjax.walls import container_acceleration, container_position, container_velocity, wall_positions

from conftest import TOL


def test_wall_layout_touching_disks_on_the_sides():
    w = np.asarray(wall_positions(100.0, 50))
    assert w.shape == (200, 2)
    # every disk centre lies on a side of the box
    on_side = np.isclose(w[:, 0], 0) | np.isclose(w[:, 0], 100) | np.isclose(w[:, 1], 0) | np.isclose(w[:, 1], 100)
    assert on_side.all()
    # no duplicates, nearest neighbour exactly 2 cm (touching disks of radius 1)
    d = np.linalg.norm(w[:, None] - w[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    np.testing.assert_allclose(d.min(1), 2.0)
    assert gj.paper_scene().config.n_wall == 200


def test_container_motion_derivatives():
    """x'(t) and x''(t) are the derivatives of x(t) = A sin(omega t) (checked by jax.grad)."""
    import jax

    A, w = 3.0, 2 * np.pi * 7.0
    rel, abs_ = TOL["float64"]["autodiff_rel"], TOL["float64"]["autodiff_abs"]
    for t in (0.0, 0.013, 0.2):
        v = jax.grad(container_position)(t, A, w)
        a = jax.grad(lambda s: container_velocity(s, A, w))(t)
        assert float(v) == pytest.approx(float(container_velocity(t, A, w)), rel=rel, abs=abs_)
        assert float(a) == pytest.approx(float(container_acceleration(t, A, w)), rel=rel, abs=abs_)


@pytest.mark.parametrize("speed", [4000.0, 6000.0])
def test_small_fast_disk_shot_into_the_crevice_does_not_escape(speed):
    """Smallest grain, at up to 3 A omega of the strongest drive, aimed exactly between two
    touching wall disks: it bounces back (the backstop holds)."""
    scene = gj.make_scene(np.array([[2.0, 51.0]]), [0.6], np.array([[-speed, 0.0]]), box_side=100.0,
                          gravity=False)
    r = gj.run(scene, steps=300, record=gj.Record(every=10))
    assert float(r.state.velocity[0, 0]) > 0  # on its way back
    assert np.asarray(r.state.position)[0, 0] > 0.6


def test_pile_driven_into_the_crevice_does_not_escape():
    pos = np.array([[2.0, 51.0], [4.05, 51.0], [6.9, 51.0]])
    scene = gj.make_scene(pos, [0.6, 1.4, 1.4], np.full((3, 2), [-4000.0, 0.0]), box_side=100.0,
                          gravity=False)
    r = gj.run(scene, steps=600, record=gj.Record(every=10))
    assert np.all(np.asarray(r.state.position) > 0.6)


@pytest.mark.slow
def test_no_escape_at_the_strongest_drive():
    """f = 80 Hz, A omega = 2000 cm/s (Gamma ~ 1000), 5 cycles: every grain stays inside the wall
    disks and the run has no fault (run() raises if a disk leaves the container)."""
    scene = gj.paper_scene(frequency=80.0, velocity=2000.0)
    r = gj.run(scene, cycles=5)
    pos = np.asarray(r.state.position)
    assert np.all((pos > 0) & (pos < 100.0))
    assert gj.run_summary(r)["balance_error"] < TOL["float32"]["balance_strong_drive"]
