"""Short names of the numpy arrays that the evaluations pass around."""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

Floats: TypeAlias = NDArray[np.float64]
"""A float64 array: returns, values, variances, probabilities."""
Ints: TypeAlias = NDArray[np.int64]
"""An int64 array: states, moves, counts."""
Bools: TypeAlias = NDArray[np.bool_]
"""A boolean array: masks and successes."""
