"""The unit constants of sva.config.schema are written as literals (a compiled module folds a
Final literal into its code): each must be the double its defining expression gives, and the
angle factors must give math.degrees / math.radians to the bit, or a run's numbers change."""

from __future__ import annotations

import math
import random

from sva.config.schema import BAR, DEG_TO_RAD, RAD_TO_DEG, RPM


def test_constants_are_their_expressions() -> None:
    assert 2.0 * math.pi / 60.0 == RPM
    assert BAR == 1.0e5
    assert 180.0 / math.pi == RAD_TO_DEG
    assert math.pi / 180.0 == DEG_TO_RAD


def test_angle_factors_are_math_degrees_and_radians() -> None:
    rng = random.Random(7)
    values = [0.0, -0.0, 1.0, -1.0, math.pi, math.pi / 2.0, 90.0, 1e-300, 1e300, math.inf,
              -math.inf] + [rng.uniform(-10.0, 10.0) for _ in range(5000)] \
        + [rng.uniform(-200.0, 200.0) for _ in range(5000)]
    for x in values:
        assert x * RAD_TO_DEG == math.degrees(x), x
        assert x * DEG_TO_RAD == math.radians(x), x
    assert math.isnan(math.nan * RAD_TO_DEG) and math.isnan(math.degrees(math.nan))
