"""``python -m jaxwork.evaluate``: see `jaxwork.evaluate.cli`."""

import sys

from .cli import main

sys.exit(main())
