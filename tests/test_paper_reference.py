"""The paper's scene is not changed by the engineering scenes: a short float64 run of the literal
and the smooth-walled paper scene, bit for bit against trajectories stored before the
rectangular cavity, the drive axis and the container-force ledger were added
(tests/data/paper_reference.npz: seed 3, 20 Hz, 600 cm/s, 400 steps).

The run is compiled as a user's is, with XLA's default options: it runs in a child process
without the parent's XLA_FLAGS (the fast lane may compile with the backend's optimisation off,
which changes the rounding, not the physics)."""
import json
import os
import pathlib
import subprocess
import sys

import pytest

from conftest import HANG_TIMEOUT

REFERENCE = pathlib.Path(__file__).parent / "data" / "paper_reference.npz"

# The child: the run, compared field by field; prints the fields that differ, as JSON.
CHILD = """
import json, sys
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import granjax
from granjax.simulate import init_state, rollout
name, options, reference = sys.argv[1], json.loads(sys.argv[2]), sys.argv[3]
ref = np.load(reference)
scene = granjax.paper_scene(20.0, 600.0, seed=3, dtype="float64", **options)
state = jax.jit(lambda s: rollout(scene.config, scene.params, s, 400))(init_state(scene))
differ = [f for f in ("position", "velocity", "spin")
          if not np.array_equal(np.asarray(getattr(state, f)), ref[name + "_" + f])]
# the ledger's first eight fields are the paper's; later fields may be added after them
if not np.array_equal(np.asarray(state.work.values)[:8], ref[name + "_work"]):
    differ.append("work")
print(json.dumps(differ))
"""


@pytest.mark.parametrize("name, options", [("literal", {}), pytest.param("smooth", {"variant": "smooth_walls"},
                                                                          marks=pytest.mark.slow)])
def test_the_paper_scene_runs_bit_for_bit_as_stored(name, options):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    root = str(pathlib.Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [root, env.get("PYTHONPATH")]))
    proc = subprocess.run([sys.executable, "-c", CHILD, name, json.dumps(options), str(REFERENCE)], env=env,
                          capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == []
