"""Process-wide JAX settings that an application may opt into; the library itself sets none.

jaxlib 0.10.2 on CPU: a batched LAPACK kernel (eigh, LU, Cholesky) splits its batch over the intra-op thread
pool that runs it and waits, so two such kernels at once on a 2-thread pool can deadlock (gdb: both
``tf_XLAEigen`` threads in ``ParallelBatchMap``). The library keeps one ``eigh`` per limit-surface fit; running
with synchronous CPU dispatch makes the hang rarer still. The command line, the benchmarks, the tests and the
notebooks call `synchronous_cpu_dispatch` once at start; a user's long CPU runs may too.
"""

import jax


def synchronous_cpu_dispatch() -> None:
    """Turn off JAX's asynchronous dispatch on CPU for this process (``jax_cpu_enable_async_dispatch``)."""
    jax.config.update("jax_cpu_enable_async_dispatch", False)
