"""The one exception type jaxwork raises for bad user input."""


class JaxworkError(ValueError):
    """Bad input, stated in one sentence that names the problem.

    The command line prints the message alone (no traceback) and exits non-zero.
    """
