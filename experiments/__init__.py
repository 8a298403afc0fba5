"""The experiment scripts: each runs as ``python experiments/NAME.py`` from any folder, and
imports as ``experiments.NAME`` (the tests do; pyproject.toml puts the repository root on
pytest's path). Run as a file, a script puts the repository root on ``sys.path`` so that
``from experiments import common`` finds this package. A file named after a script and a part
(``readings_runs.py``, ``common_points.py``, ...) holds that part of the script: a module that
the script imports, not a command of its own."""
import os


def results_path(*parts) -> str:
    """A path under experiments/results: relative to the working folder when it lies below it
    (``experiments/results`` from the repository root), else absolute."""
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", *parts)
    try:
        relative = os.path.relpath(path)
    except ValueError:  # another drive
        return path
    return path if relative.startswith(os.pardir) else relative
