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

import jax  # noqa: E402  (after XLA_FLAGS)

jax.config.update("jax_enable_x64", True)
# jaxlib 0.10.2 on CPU: a batched LAPACK kernel (eigh, LU, Cholesky) splits its batch over the intra-op pool
# that runs it and waits, so two at once on a 2-thread pool deadlock (gdb: both tf_XLAEigen threads in
# ParallelBatchMap). The library keeps one eigh per limit-surface fit; synchronous dispatch made the hang rarer
# still in our runs. Tests only: the library sets no global configuration.
jax.config.update("jax_cpu_enable_async_dispatch", False)


# Groups longest first (a worker takes the next group when it runs dry), so that the run does not end on one
# long group: the notebooks (the slowest two first), then the slowest files (`pytest --durations`, 2 cores),
# then the rest in file order.
SLOW_FIRST = ("02_refinement", "03_evaluation", "test_refine", "test_contact", "test_solver_reference",
              "test_score_reference", "test_solver", "test_scoring", "test_cli", "test_solver_work", "test_evaluate",
              "test_sim")


def _is_notebook(item):
    return item.path.name == "test_0_notebooks.py"


def _group(item):
    return item.name if _is_notebook(item) else item.path.stem


def pytest_collection_modifyitems(config, items):
    """Keep each test file on one xdist worker (its module fixtures compile once), except the notebooks,
    which are independent and the slowest tests: each notebook is its own group so both workers run them.
    Groups are handed out in the order of the items (pyproject turns off xdist's reordering by test count,
    which put the one-test notebook groups last): notebooks first, then by `SLOW_FIRST`, then the rest."""
    import pytest

    def rank(item):
        name = item.callspec.id.removesuffix(".ipynb") if _is_notebook(item) else item.path.stem
        return not _is_notebook(item), SLOW_FIRST.index(name) if name in SLOW_FIRST else len(SLOW_FIRST)

    items.sort(key=rank)  # stable: file order within a rank
    for item in items:
        item.add_marker(pytest.mark.xdist_group(_group(item)))
