"""``python -m gridkit``: the ``gridkit`` command (:func:`gridkit.cli.main`), for an environment
whose scripts directory is not on the path.

Examples
--------
``python -m gridkit run case_studies/stadium/stadium.toml --out out/stadium``
"""

import sys

from gridkit.cli import main

if __name__ == "__main__":
    sys.exit(main())
