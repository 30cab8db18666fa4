import jax

jax.config.update("jax_enable_x64", True)
# jaxlib 0.10.2 on CPU intermittently hangs waiting for the result of the differentiated contact chain
# (about 1 run in 3 for a 250-grasp value_and_grad batch) when dispatch is asynchronous; synchronous
# dispatch has not hung in our runs. Tests only: the library sets no global configuration.
jax.config.update("jax_cpu_enable_async_dispatch", False)
