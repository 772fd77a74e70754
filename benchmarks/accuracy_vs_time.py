"""What accuracy costs in time: ``texbake bench`` (the code lives in :mod:`texbake.bench`).

``python benchmarks/accuracy_vs_time.py [--quick] [-o DIR] [--update-docs]`` is the
same as ``texbake bench``: the module is part of the package so an installed texbake
can measure itself; this file stays where the benchmarks are looked for.
"""

import sys

from texbake.bench import main

if __name__ == "__main__":
    sys.exit(main())
