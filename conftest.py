"""pytest set-up shared by the test suite and the docstring examples (``--doctest-modules``)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from _pytest.doctest import DoctestItem


@pytest.fixture(autouse=True)
def _doctest_numpy_printing(request: pytest.FixtureRequest) -> Iterator[None]:
    """Docstring examples print numpy values as numpy < 2 did (``1.0``, not
    ``np.float64(1.0)``), so one example reads the same whatever numpy is installed."""
    if not isinstance(request.node, DoctestItem):
        yield
        return
    saved = np.get_printoptions()
    np.set_printoptions(legacy="1.25")
    try:
        yield
    finally:
        np.set_printoptions(**saved)
