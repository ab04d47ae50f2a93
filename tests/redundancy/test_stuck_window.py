"""StuckAtDetector keeps its window in lists with head indices (compacted now and then): over
long runs its verdicts and onsets are those of the window computed from scratch every sample."""

from __future__ import annotations

import random

import pytest

from sva.redundancy.detectors import FAULT, OK, UNKNOWN, Observation, StuckAtDetector, Verdict


def _naive(history: list[tuple[float, float, float]], window: float, flat: float,
           min_motion: float, follow: float) -> tuple[Verdict, float | None]:
    t, value, reference = history[-1]
    inside = [h for h in history if h[0] >= t - window - 1e-9]
    first = inside[0]
    if t - first[0] < window - 1e-9:
        return UNKNOWN, None
    values = [h[1] for h in inside]
    if max(values) - min(values) <= flat:
        return FAULT, first[0]
    if min_motion > 0.0:
        ref_motion = abs(reference - first[2])
        if ref_motion >= min_motion:
            verdict = FAULT if abs(value - first[1]) < follow * ref_motion else OK
            return verdict, first[0]
    return OK, first[0]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_long_runs_match_the_window_from_scratch(seed: int) -> None:
    rng = random.Random(seed)
    window, flat, min_motion, follow = 0.3, 0.05, 1.0, 0.2
    det = StuckAtDetector(window, flat, min_motion=min_motion, follow_ratio=follow)
    history: list[tuple[float, float, float]] = []
    value = reference = 0.0
    verdicts = set()
    for k in range(6000):
        t = 0.01 * (k + 1)
        mode = (k // 250) % 4  # noisy, flat (stuck), ramping with the twin, twin moving alone
        if mode == 0:
            value = rng.gauss(0.0, 0.2)
        elif mode == 2:
            value += 0.05
            reference += 0.05
        elif mode == 3:
            reference += 0.05
        if k == 3000:
            det.reset()
            history.clear()
        history.append((t, value, reference))
        got = det.update(Observation(t, value, reference))
        want, onset = _naive(history, window, flat, min_motion, follow)
        assert got == want, k
        if onset is not None:
            assert det.onset == onset, k
        verdicts.add(got)
        # memory stays bounded: the consumed heads are dropped
        assert len(det._buf) < 200 and len(det._max) < 200 and len(det._min) < 200
    assert verdicts == {OK, FAULT, UNKNOWN}
