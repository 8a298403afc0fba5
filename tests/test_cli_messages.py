"""The command line words library errors from their fields and advice keys, never from their
text: a reworded library message keeps the command line's wording."""
import pytest

import granjax as gj
from granjax import errors
from granjax.cli.messages import ADVICE, FIELD_OPTIONS, cli_terms
from granjax.errors import Field, SceneError


def test_every_advice_of_the_library_has_the_command_lines_words():
    assert set(ADVICE) == set(errors.ADVICE)


def test_a_field_is_named_by_its_option_and_the_advice_in_the_command_lines_words():
    e = SceneError(Field("n_grains"), " must be a positive integer, got 0", field="n_grains")
    assert str(e) == "n_grains must be a positive integer, got 0"
    assert cli_terms(e) == f"{FIELD_OPTIONS['n_grains']} must be a positive integer, got 0"
    e = SceneError("dt = 1 s is too long.", field="dt", advice="smaller_dt")
    assert str(e) == f"dt = 1 s is too long. {errors.ADVICE['smaller_dt']}"
    assert cli_terms(e) == f"dt = 1 s is too long. {ADVICE['smaller_dt']}"
    assert cli_terms("a message\n stored  in a file") == "a message stored in a file"


def test_the_library_errors_carry_their_field_and_advice():
    with pytest.raises(SceneError) as stiff:
        gj.paper_scene(dt=0.01, n_grains=20)
    assert (stiff.value.field, stiff.value.advice) == ("dt", "smaller_dt")
    with pytest.raises(SceneError) as coarse:
        gj.paper_scene(velocity=5.0, n_grains=20)
    assert (coarse.value.field, coarse.value.advice) == ("dtype", "float64")
    with pytest.raises(SceneError) as none:
        gj.paper_scene(n_grains=0)
    assert none.value.field == "n_grains" and cli_terms(none.value).startswith("--grains must")


def test_a_reworded_library_advice_keeps_the_command_lines_words(monkeypatch):
    monkeypatch.setitem(errors.ADVICE, "smaller_dt", "Pick another step (the Python wording changed)")
    with pytest.raises(SceneError) as e:
        gj.paper_scene(dt=0.01, n_grains=20)
    assert "Pick another step" in str(e.value)
    assert cli_terms(e.value).endswith(ADVICE["smaller_dt"]) and "Pick another" not in cli_terms(e.value)


def test_an_unstable_run_says_what_cures_it_in_the_command_lines_words():
    s = gj.make_scene([[10.0, 10.0], [12.2, 10.0]], [1.0, 1.0], [[500.0, 0.0], [-500.0, 0.0]], box_side=30.0,
                      walls=False, gravity=False, dt=3e-3, allow_unstable_dt=True, dtype="float64")
    with pytest.raises(gj.SimulationError) as info:
        gj.run(s, steps=200, record=gj.Record(every=1))
    e = info.value
    assert e.advice == "unstable_dt" and ".state" in str(e) and errors.ADVICE["unstable_dt"] in str(e)
    assert cli_terms(e) == f"{e.reason} {ADVICE['unstable_dt']}" and ".state" not in cli_terms(e)
