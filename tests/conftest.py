import numpy as np
import pytest
import warp as wp

import warpdem  # noqa: F401  (sets Warp's log level)

wp.init()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
