"""The smoother's keys: ISAM2's per-type relinearization thresholds find a variable by its
key's character, so the shorthand symbols must carry exactly those characters."""

from __future__ import annotations

import gtsam

from agrinav_fg import keys


def test_shorthand_keys_carry_the_threshold_characters():
    for sym, ch in ((keys.X, keys.POSE), (keys.V, keys.VELOCITY), (keys.B, keys.BIAS),
                    (keys.C, keys.COLORED), (keys.S, keys.SCALE)):
        k = sym(7)
        assert chr(gtsam.Symbol(k).chr()) == ch and gtsam.Symbol(k).index() == 7
    assert len({keys.POSE, keys.VELOCITY, keys.BIAS, keys.COLORED, keys.SCALE}) == 5
