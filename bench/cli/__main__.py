"""``python -m o3bench.bench.cli``: the ``o3bench`` command."""

import sys

from o3bench.bench.cli import main

sys.exit(main())
