import os

# Compile time is most of this suite's time (each test module compiles its own programs). Two XLA:CPU settings
# compile faster with the same semantics: without the newer fusion emitters (the whole suite 680 → 592 s on 2
# cores) and at LLVM backend optimisation level 0 (564 → 532 s). Their code runs slower (the pad raster ~2×),
# so the run-time-bound tests ask for XLA's defaults back (`RUN_TIME_COMPILER_OPTIONS`; the notebooks that run
# long drop `BACKEND_LEVEL_0`). Set before jax is imported; the workers, notebook kernels and CLI subprocesses
# inherit it. The library itself sets no flags.
FUSION_EMITTERS_OFF = "--xla_cpu_use_fusion_emitters=false"
BACKEND_LEVEL_0 = "--xla_backend_optimization_level=0"
RUN_TIME_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": True, "xla_backend_optimization_level": 2}
if "xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = " ".join([os.environ.get("XLA_FLAGS", ""), FUSION_EMITTERS_OFF, BACKEND_LEVEL_0]).strip()

# The command line keeps compiled programs in a persistent cache (`jaxwork.runtime.use_compilation_cache`,
# ~/.cache/jaxwork/xla) and turns it on for its whole process: the in-process CLI tests would turn it on for the
# rest of their worker, write to the user's home and make the next run's times exclude compilation. Off for the
# tests unless JAXWORK_CACHE is set; the workers, notebook kernels and CLI subprocesses inherit it.
os.environ.setdefault("JAXWORK_CACHE", "off")

import jax  # noqa: E402  (after XLA_FLAGS)
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)
# The jaxlib 0.10 CPU hang (two batched LAPACK kernels at once on a 2-thread pool): `jaxwork.runtime` says why.
from jaxwork.runtime import synchronous_cpu_dispatch  # noqa: E402

synchronous_cpu_dispatch()
# Start the backends now, with one CPU device: the in-process CLI tests call `runtime.use_cpu_cores`, which would
# otherwise give a worker whose first test is one of them a device per core (`tests/test_devices.py` runs two).
jax.devices()


# ---------------------------------------------------------------------------------------------- tiers
#
# The fast tier (the README's `python -m pytest -q`: pyproject's addopts deselect `slow`) checks every stage
# against something independent in a few minutes on two cores; `-m slow` runs the rest (reference sweeps over
# hundreds of grasps, thousands of HiGHS solves, the notebooks, MuJoCo trials, subprocess runs) and
# `-m "slow or not slow"` the whole suite. A `reference`, `notebook` or `sim` test is slow too (added below).
SLOW_KINDS = ("reference", "notebook", "sim")

# Groups longest first (a worker takes the next group when it runs dry), so that the run does not end on one
# long group: the notebooks (slowest first), then the slowest files (`pytest --durations`, 2 cores, per tier),
# then the rest in file order. Fast-tier and slow-tier times differ, so each tier has its own order.
SLOW_FIRST = ("02_refinement", "linearized_vs_exact", "03_evaluation", "04_exact_minimal_work", "01_quickstart",
              "test_scoring", "test_solver", "test_contact", "test_reference_agreement", "test_refine", "test_cli",
              "test_sim", "test_solver_work", "test_evaluate")  # groups (`_group`)
FAST_FIRST = ("test_solver", "test_refine", "test_scoring", "test_contact", "test_cli", "test_solver_work",
              "test_dual", "test_evaluate", "test_solver_cone_reference", "test_reference_agreement", "test_sampling",
              "test_friction_limit_surface", "test_stiffness")


def _is_notebook(item):
    """A notebook's execution (tests/test_0_notebooks.py, parametrised by notebook)."""
    return item.path.name == "test_0_notebooks.py" and hasattr(item, "callspec")


# Files that compile the same programs share a group (one worker): the reference comparisons reuse the
# programs of the files whose stage they compare (the score pipeline on the suite's cup grasps; `solve_one`).
SHARED_GROUPS = {"test_scoring_reference": "test_scoring", "test_solver_reference": "test_solver",
                 "test_evaluate_protocol": "test_evaluate"}


def _group(item):
    return item.name if _is_notebook(item) else SHARED_GROUPS.get(item.path.stem, item.path.stem)


@pytest.hookimpl(tryfirst=True)  # before `-m` deselects
def pytest_collection_modifyitems(config, items):
    """Mark every `reference`, `notebook` and `sim` test `slow`; keep each test file on one xdist worker (its
    module fixtures compile once), except the notebooks, which are independent and the slowest tests: each
    notebook is its own group so both workers run them. Groups are handed out in the order of the items
    (pyproject turns off xdist's reordering by test count, which put the one-test notebook groups last):
    notebooks first, then by `SLOW_FIRST` (the fast tier: `FAST_FIRST`), then the rest."""
    for item in items:
        if any(item.get_closest_marker(kind) for kind in SLOW_KINDS) and not item.get_closest_marker("slow"):
            item.add_marker(pytest.mark.slow)
    order = FAST_FIRST if (config.option.markexpr or "").strip() == "not slow" else SLOW_FIRST

    def rank(item):
        name = item.callspec.id.removesuffix(".ipynb") if _is_notebook(item) else _group(item)
        return not _is_notebook(item), order.index(name) if name in order else len(order)

    items.sort(key=rank)  # stable: file order within a rank
    for item in items:
        item.add_marker(pytest.mark.xdist_group(_group(item)))


# ---------------------------------------------------------------------------------------------- shared fixtures
#
# One object and one batch of grasps for the whole suite (float64: jax_enable_x64 above), so that programs
# compiled for them (the baked mesh, the contact and solver programs at 8 grasps) are shared by the files that
# run on the same worker.


@pytest.fixture(scope="session")
def cup():
    """The built-in thin-walled cup (`jaxwork.cup()`); `contact.baked_geometry` keeps its baked mesh."""
    import jaxwork as jw

    return jw.cup()


@pytest.fixture(scope="session")
def cup_grasps(cup):
    """8 collision-checked antipodal grasps on the cup (seed 5), a float64 batched `jaxwork.Grasp`."""
    import jax.numpy as jnp

    import jaxwork as jw

    grasps = jw.sample_grasps(cup, 8, seed=5, dtype=jnp.float64)
    assert grasps.width.shape == (8,) and grasps.width.dtype == jnp.float64
    return grasps

