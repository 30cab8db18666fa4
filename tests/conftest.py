import jax

jax.config.update("jax_enable_x64", True)
# jaxlib 0.10.2 on CPU: a batched LAPACK kernel (eigh, LU, Cholesky) splits its batch over the intra-op pool
# that runs it and waits, so two at once on a 2-thread pool deadlock (gdb: both tf_XLAEigen threads in
# ParallelBatchMap). The library keeps one eigh per limit-surface fit; synchronous dispatch made the hang rarer
# still in our runs. Tests only: the library sets no global configuration.
jax.config.update("jax_cpu_enable_async_dispatch", False)


def pytest_collection_modifyitems(config, items):
    """Keep each test file on one xdist worker (its module fixtures compile once), except the notebooks,
    which are independent and the slowest tests: each notebook is its own group so both workers run them
    (test_0_notebooks.py is named to be collected, and so handed out, first: the long groups start early)."""
    import pytest

    for item in items:
        group = item.name if item.path.name == "test_0_notebooks.py" else item.path.stem
        item.add_marker(pytest.mark.xdist_group(group))
