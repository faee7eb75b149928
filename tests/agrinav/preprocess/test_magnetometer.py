"""The magnetometer heading's rotations (agrinav.preprocess.magnetometer)."""

from __future__ import annotations

import numpy as np

from agrinav.frames import level_from_tractor
from agrinav.preprocess.magnetometer import rotate, rotate_transposed


def test_rotate_sums_as_einsum_did_bit_for_bit():
    """The magnetometer's column-by-column rotations give einsum's numbers exactly (the
    heading and its fit unchanged), for one vector and for a run's samples."""
    rng = np.random.default_rng(11)
    for n in (None, 1, 2, 3, 1000):
        shape = () if n is None else (n,)
        r = level_from_tractor(rng.normal(scale=0.5, size=shape),
                               rng.normal(scale=0.5, size=shape))
        v = rng.normal(scale=30.0, size=shape + (3,))
        assert rotate(r, v).tobytes() == np.einsum("...ij,...j->...i", r, v).tobytes()
        if n is not None:
            assert rotate_transposed(r, v).tobytes() == np.einsum("nji,nj->ni", r, v).tobytes()
