"""The house's one-way imports: every granjax module sits on a floor, and imports (at the top or
inside a function) only reach floors below it. A new module must be given its floor here."""
import ast
import inspect
import pathlib

import pytest

from conftest import HANG_TIMEOUT

ROOT = pathlib.Path(__file__).resolve().parents[1] / "granjax"

# Floors, lowest first. The configuration at the ground (the constants and errors, JAX-free),
# and the file safety beside the scene (JAX-free too); kernels; the step; batching; the one
# host driver; observables; protocols and tools on the engine; sweeps and views; the CLI on top.
FLOORS = [
    ("_pytree", "errors", "constants"),
    ("materials", "fill", "checks", "ensemble"),  # grain materials, fill rules, input checks, the runs
    # behind an estimate: JAX-free, on the constants
    ("cli.limits",),
    ("scene", "files"),
    ("contact", "walls", "integrators", "ledger", "neighbors.capacity"),
    ("neighbors.pairs",),
    ("neighbors.jaxmd",),
    ("neighbors",),
    ("placement", "timestep", "forces"),
    ("build", "simulate"),
    ("batch",),
    ("engine",),
    ("observables", "fit"),
    ("damper",),  # what the container feels, from a run's ledger (the protocols report it)
    ("protocols", "collide", "bench", "calibrate", "io", "schedule", "cavity"),
    ("cli.args",),  # the command line's argparse types: JAX-free (see below)
    ("sweep_spec",),  # a sweep: its spec and grids, its store, its tasks and their running,
    ("sweep_store",),
    ("sweep_run",),
    ("sensitivity", "sweep", "export"),  # and granjax.sweep, their public entry
    ("optimise",),  # the design loop, on the design store (io)
    ("design", "cavity_design", "movie", "plot"),  # designs: the paper's box, the engineer's cavity
    ("",),  # the package's __init__: the public API, re-exported
    ("cli.messages", "cli.signals"),  # the command line: a thin layer over the public API
    ("cli.checks",),
    ("cli.cavity",),  # granjax run --cavity: its options and checks
    ("cli.cavity_design",),  # granjax design --cavity
    ("cli.run", "cli.sweep", "cli.plot", "cli.study", "cli.tools"),
    ("cli",),
    ("__main__",),
]
FLOOR = {name: k for k, names in enumerate(FLOORS) for name in names}


def _module_name(path: pathlib.Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: pathlib.Path):
    """(imported granjax module, line) for every relative import of the file."""
    name = _module_name(path)
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    package = [p for p in package if p]
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.ImportFrom) or node.level == 0:
            continue
        base = package[:len(package) - (node.level - 1)]
        if node.module:
            yield ".".join(base + node.module.split(".")), node.lineno
        else:
            for alias in node.names:
                target = ".".join(base + [alias.name])
                # "from . import x" names a module only where x is one
                yield (target if target in FLOOR else ".".join(base)), node.lineno


FILES = sorted(ROOT.rglob("*.py"))


def test_every_module_has_a_floor():
    missing = [_module_name(p) for p in FILES if _module_name(p) not in FLOOR]
    assert not missing, f"give these modules a floor in tests/test_layout.py: {missing}"


@pytest.mark.parametrize("path", FILES, ids=lambda p: _module_name(p) or "__init__")
def test_imports_only_reach_down(path):
    name = _module_name(path)
    up = [(target, line) for target, line in _imports(path)
          if target in FLOOR and target != name and FLOOR[target] >= FLOOR[name]]
    assert not up, f"{name or 'granjax'} imports upwards or sideways: {up}"


# The modules a front end may import before JAX starts: they import no JAX, directly or not.
JAX_FREE = ("errors", "constants", "files", "materials", "fill", "checks", "ensemble")


def test_the_jax_free_modules_start_no_jax():
    """Loaded on their own (the package's __init__, which imports the engine, left out),
    granjax.errors, granjax.constants, granjax.files, granjax.materials and granjax.fill
    leave JAX unimported."""
    import subprocess
    import sys

    code = ("import sys, types; pkg = types.ModuleType('granjax'); pkg.__path__ = [sys.argv[1]]; "
            "sys.modules['granjax'] = pkg; "
            + "; ".join(f"import granjax.{name}" for name in JAX_FREE)
            + "; print(sorted(m for m in sys.modules if m == 'jax' or m.startswith('jax.')))")
    out = subprocess.run([sys.executable, "-c", code, str(ROOT)], capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_the_names_in_constants_are_the_ones_the_modules_define():
    """granjax.constants' variant and integrator names are the keys of the tables that define
    them (granjax.build.VARIANTS, granjax.integrators.SCHEMES)."""
    from granjax import build, constants, integrators

    assert tuple(build.VARIANTS) == constants.VARIANT_NAMES
    assert tuple(integrators.SCHEMES) == constants.INTEGRATORS == build.INTEGRATORS


# Every function of granjax and of the experiment scripts is at most this many lines, docstring
# included, and every module under MAX_MODULE_LINES.
MAX_FUNCTION_LINES = 60
MAX_MODULE_LINES = 500
EXPERIMENTS = ROOT.parent / "experiments"
SHORT_FILES = FILES + sorted(EXPERIMENTS.glob("*.py"))


def _short_name(path: pathlib.Path) -> str:
    """granjax's module name (``granjax`` for its __init__), or experiments.NAME for a script."""
    if path.parent == EXPERIMENTS:
        return f"experiments.{path.stem}"
    return _module_name(path) or "granjax"


def test_the_size_bar_covers_the_experiment_scripts():
    names = [_short_name(p) for p in SHORT_FILES]
    assert "experiments.readings" in names and "experiments.common" in names and "granjax" in names


@pytest.mark.parametrize("path", SHORT_FILES, ids=_short_name)
def test_the_functions_and_modules_are_short(path):
    text = path.read_text()
    long = [(node.name, node.end_lineno - node.lineno + 1) for node in ast.walk(ast.parse(text))
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES]
    assert not long, f"{_short_name(path)}: functions over {MAX_FUNCTION_LINES} lines: {long}"
    assert len(text.splitlines()) < MAX_MODULE_LINES, f"{_short_name(path)}: {len(text.splitlines())} lines"


def test_a_long_function_is_caught():
    body = "\n".join(f"    x{k} = {k}" for k in range(MAX_FUNCTION_LINES))
    (node,) = ast.parse(f"def f():\n{body}\n").body
    assert node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES


# Every public function of granjax (the names of granjax._EXPORTS, and the public methods of the
# classes among them) that takes two or more parameters besides self says what they are in an
# Args: section, and what it gives back in a Returns: section (or Raises: / Yields:).
GIVES_BACK = ("Returns:", "Raises:", "Yields:")


def _lacks_args_and_returns(fn) -> bool:
    """Whether ``fn`` takes two or more parameters (self and cls aside) and its docstring lacks
    Args: or all of :data:`GIVES_BACK`."""
    params = [p for p in inspect.signature(fn).parameters if p not in ("self", "cls")]
    doc = inspect.getdoc(fn) or ""
    return len(params) >= 2 and not ("Args:" in doc and any(section in doc for section in GIVES_BACK))


def _public_functions() -> dict:
    """{qualified name: function} of granjax's exported functions and its exported classes'
    public methods."""
    import granjax

    out = {}
    for name in granjax._EXPORTS:
        obj = getattr(granjax, name)
        if inspect.isfunction(obj):
            out[name] = obj
        elif inspect.isclass(obj):
            for attr, value in vars(obj).items():
                value = value.__func__ if isinstance(value, (classmethod, staticmethod)) else value
                if not attr.startswith("_") and inspect.isfunction(value):
                    out[f"{name}.{attr}"] = value
    return out


def test_the_public_functions_document_their_arguments():
    functions = _public_functions()
    assert {"run", "paper_scene", "make_scene", "damping", "calibrate_material"} <= set(functions)
    missing = sorted(name for name, fn in functions.items() if _lacks_args_and_returns(fn))
    assert not missing, f"give these an Args: and a Returns: (or Raises:/Yields:) section: {missing}"


def test_a_function_without_args_or_returns_is_caught():
    def summary_only(a, b):
        """The sum."""

    def no_returns(a, b):
        """The sum.

        Args:
          a, b: two numbers.
        """

    def documented(a, b):
        """The sum.

        Args:
          a, b: two numbers.

        Returns:
          a + b.
        """

    def refuses(a, *, b):
        """Refuse.

        Args:
          a, b: anything.

        Raises:
          ValueError: always.
        """

    def one_parameter(a):
        """The double."""

    assert _lacks_args_and_returns(summary_only) and _lacks_args_and_returns(no_returns)
    assert not any(map(_lacks_args_and_returns, (documented, refuses, one_parameter)))


# The argparse types load without the granjax package (whose __init__ imports JAX): a package
# object of their own stands for granjax.cli, so their relative import of .limits resolves
# and nothing else of granjax runs. JAX must stay unloaded, and the types work.
ARGS_ALONE = """
import sys, types
root = sys.argv[1]
for name, folder in (("granjax", root), ("granjax.cli", root + "/cli")):  # stand-ins: no __init__ runs
    package = types.ModuleType(name)
    package.__path__ = [folder]
    sys.modules[name] = package
import granjax.cli.args as args
assert args.number("x", lo=0)("2.5") == 2.5 and args.seed_set("3") == (0, 1, 2)
assert args.dask_address("local:2") == "local:2" and args.float_list("f", 10)("1,2") == [1.0, 2.0]
loaded = sorted(m for m in sys.modules if m.split(".")[0] in ("jax", "jaxlib", "numpy", "granjax"))
assert set(loaded) <= {"granjax", "granjax.cli", "granjax.cli.args", "granjax.cli.limits", "granjax.constants"}, loaded
print("jax-free")
"""


def test_the_argparse_types_import_no_jax():
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-c", ARGS_ALONE, str(ROOT)], capture_output=True, text=True,
                       timeout=HANG_TIMEOUT)
    assert p.returncode == 0 and p.stdout.strip() == "jax-free", p.stderr


def test_importing_the_jax_free_modules_imports_no_jax():
    """granjax's __init__ loads its public names on first use: the JAX-free modules import in a
    fresh interpreter without JAX (the command line checks its input before JAX starts)."""
    import subprocess
    import sys

    code = ("import sys, granjax, granjax.constants, granjax.errors, granjax.files, granjax.materials, "
            "granjax.fill, granjax.checks, granjax.ensemble; assert 'jax' not in sys.modules, 'jax imported'; "
            "assert granjax.__version__; import granjax as gj; gj.paper_scene; assert 'jax' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT.parent, timeout=HANG_TIMEOUT)
    # the command line: --help and a refused argument start no JAX
    code = ("import sys\nfrom granjax.cli import main\nfor argv in (['--help'], ['run', '--frequency', '-3']):\n"
            "    try:\n        main(argv)\n    except SystemExit:\n        pass\n"
            "assert 'jax' not in sys.modules, 'jax imported'\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT.parent, timeout=HANG_TIMEOUT,
                   capture_output=True)
