"""Residual detectors: their false-alarm design holds on healthy noise, and they catch bias,
drift and noise faults within stated latencies."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sva.redundancy.detectors import Observation, Verdict
from sva.redundancy.residual import (
    RestCusum,
    RoughnessDetector,
    TwinAgreement,
    TwinRate,
    _Slope,
    cusum_arl0,
    cusum_threshold,
    samples_per_false_alarm,
)

DT = 0.01
SIGMA = 0.03  # deg, the position sensor's noise
ARL0 = samples_per_false_alarm(1e-4, DT)  # the default design: 1e-4 false alarms per hour


def test_threshold_inverts_the_run_length_and_grows_with_it() -> None:
    for k in (0.5, 1.0, 2.0):
        h = cusum_threshold(k, 1e6)
        assert cusum_arl0(k, h) == pytest.approx(1e6, rel=1e-6)
        assert cusum_threshold(k, 1e8) > h
    with pytest.raises(ValueError, match="k must be > 0"):
        cusum_threshold(0.0, 100.0)


def test_siegmund_run_length_matches_a_simulation() -> None:
    # The design formula against Monte-Carlo, at a run length short enough to simulate.
    rng = np.random.default_rng(11)
    k, arl0 = 1.0, 400.0
    h = cusum_threshold(k, arl0)
    lengths = []
    for _ in range(300):
        s, n = 0.0, 0
        while s <= h:
            s = max(0.0, s + float(rng.standard_normal()) - k)
            n += 1
        lengths.append(n)
    assert float(np.mean(lengths)) == pytest.approx(arl0, rel=0.2)


def rest_run(values: list[float], *, at_rest: bool = True) -> tuple[list[Verdict], RestCusum]:
    det = RestCusum(SIGMA, 100, 1.0, ARL0)
    out = [det.update(Observation(i * DT, v, at_rest=at_rest)) for i, v in enumerate(values)]
    return out, det


def test_rest_cusum_no_false_alarm_in_a_noisy_hour_at_rest() -> None:
    rng = np.random.default_rng(3)
    det = RestCusum(SIGMA, 100, 1.0, ARL0)
    faults = 0
    for i, z in enumerate(rng.standard_normal(360_000)):
        faults += det.update(Observation(i * DT, 45.0 + SIGMA * float(z), at_rest=True)) \
            == Verdict.FAULT
    assert faults == 0 and det.ready


@pytest.mark.parametrize(("rate", "max_bias"), [(0.1, 0.1), (0.5, 0.2), (5.0, 0.6)])
def test_rest_cusum_catches_a_drift_early(rate: float, max_bias: float) -> None:
    rng = np.random.default_rng(4)
    start = 300  # samples: the reference is built from the first 100
    values = [45.0 + SIGMA * float(z) + (rate * (i - start) * DT if i > start else 0.0)
              for i, z in enumerate(rng.standard_normal(3000))]
    verdicts, det = rest_run(values)
    first = verdicts.index(Verdict.FAULT)
    assert (first - start) * DT * rate < max_bias  # the drift's bias at detection
    assert start * DT - 0.2 <= det.onset <= first * DT  # the change point before detection


def test_rest_cusum_catches_a_small_bias_step_in_samples() -> None:
    rng = np.random.default_rng(5)
    values = [45.0 + SIGMA * float(z) + (0.3 if i >= 300 else 0.0)
              for i, z in enumerate(rng.standard_normal(400))]
    verdicts, _ = rest_run(values)
    assert 300 <= verdicts.index(Verdict.FAULT) <= 305


def test_rest_cusum_is_idle_while_moving_and_restarts_its_reference() -> None:
    verdicts, det = rest_run([10.0 + i for i in range(50)], at_rest=False)
    assert set(verdicts) == {Verdict.IDLE} and not det.ready
    det = RestCusum(SIGMA, 10, 1.0, ARL0)
    for i in range(5):
        det.update(Observation(i * DT, -30.0, at_rest=True))
    det.objection()  # another detector objects: those samples are not the rest level
    for i in range(5, 16):
        det.update(Observation(i * DT, 45.0, at_rest=True))
    assert det.reference == pytest.approx(45.0)


def test_twin_agreement_uses_the_twins_own_error() -> None:
    det = TwinAgreement(SIGMA, 10, 5.0)
    rng = np.random.default_rng(6)

    def run(offset: float, twin_sigma: float, n: int = 200) -> list[Verdict]:
        return [det.update(Observation(i * DT, 40.0 + offset + SIGMA * float(z), twin=40.0,
                                       twin_sigma=twin_sigma))
                for i, z in enumerate(rng.standard_normal(n))]

    assert Verdict.FAULT not in run(2.0, 1.0)  # 2 deg off a twin known to +-1 deg: fine
    det.forget()
    assert Verdict.FAULT in run(2.0, 0.2)  # ... but not a twin known to 0.2 deg
    det.forget()
    assert set(run(50.0, math.inf)) == {Verdict.IDLE}  # an unknown twin says nothing


def test_twin_agreement_drops_old_residuals_when_the_twin_is_re_anchored() -> None:
    det = TwinAgreement(SIGMA, 10, 5.0)
    verdicts = [det.update(Observation(i * DT, 41.5, twin=40.0, twin_sigma=1.0))
                for i in range(10)]
    assert verdicts[-1] == Verdict.OK  # a twin 1.5 deg off, with sigma 1: agrees
    # re-anchored: sigma drops; the old residuals must not be judged against the new sigma
    assert det.update(Observation(0.1, 41.5, twin=41.5, twin_sigma=0.01)) == Verdict.UNKNOWN


@pytest.mark.parametrize("factor", [20.0, 3.0])
def test_roughness_catches_extra_noise_in_motion(factor: float) -> None:
    rng = np.random.default_rng(7)
    det = RoughnessDetector(SIGMA, 20, 1e-4 * 20 * DT / 3600.0)
    verdicts = []
    for i, z in enumerate(rng.standard_normal(2000)):
        angle = 45.0 + 40.0 * math.sin(0.2 * i * DT)  # a smooth stroke
        noise = SIGMA * (factor if i >= 1000 else 1.0)
        verdicts.append(det.update(Observation(i * DT, angle + noise * float(z))))
    assert Verdict.FAULT not in verdicts[:1000]
    first = verdicts.index(Verdict.FAULT)
    assert 1000 <= first <= 1000 + (2 if factor > 10 else 10) * 20


def test_roughness_no_false_alarm_in_a_noisy_hour_of_strokes() -> None:
    rng = np.random.default_rng(8)
    det = RoughnessDetector(SIGMA, 20, 1e-4 * 20 * DT / 3600.0)
    faults = 0
    for i, z in enumerate(rng.standard_normal(360_000)):
        angle = 45.0 + 44.0 * math.sin(2.0 * math.pi * i * DT / 20.0)
        faults += det.update(Observation(i * DT, angle + SIGMA * float(z))) == Verdict.FAULT
    assert faults == 0


def test_flat_line_threshold_meets_its_false_alarm_rate() -> None:
    from sva.redundancy.residual import flat_line_threshold, range_below_probability

    n = 31  # a 0.3 s stuck window at 100 Hz
    w = flat_line_threshold(n, 1e-4, DT)
    per_window = range_below_probability(w, n)
    assert per_window * 3600.0 / DT == pytest.approx(1e-4, rel=0.01)  # sliding windows/h
    assert 1.0 < w < 1.67  # tighter than the old 0.05 deg (1.67 sigma: ~0.1 alarms/h)
    # the old fixed 0.05 deg (1.67 sigma of the position sensor) looked flat far too often
    assert range_below_probability(1.67, n) * 3600.0 / DT > 0.1
    # and the formula agrees with a simulation where the probability is large enough to see
    rng = np.random.default_rng(9)
    ranges = np.ptp(rng.standard_normal((200_000, 5)), axis=1)
    assert float(np.mean(ranges < 0.5)) == pytest.approx(range_below_probability(0.5, 5),
                                                          rel=0.1)


def test_a_stuck_sensor_is_still_flat_under_the_designed_threshold() -> None:
    from sva.config.schema import ActuatorConfig
    from sva.firmware.parts import stuck_position_threshold

    cfg = ActuatorConfig()
    w = stuck_position_threshold(cfg)
    quantum = cfg.sensors.position.quantum
    assert 2.0 * quantum < w < 0.05  # a constant reading (range 0 or 1 ADC step) is flat


def test_running_slope_is_the_least_squares_slope() -> None:
    rng = np.random.default_rng(11)
    r = np.cumsum(rng.standard_normal(300)) * 0.01
    slope = _Slope(50, DT)
    got = [slope.add(float(v)) for v in r]
    assert got[48] is None and got[49] is not None
    for k in (49, 120, 299):
        want = np.polyfit(np.arange(50) * DT, r[k - 49:k + 1], 1)[0]
        assert got[k] == pytest.approx(want, rel=1e-9, abs=1e-9)
    slope.reset()
    assert slope.add(1.0) is None  # a reset starts a new window


# The twin's rate error in steady motion: 0.5 % of 10 deg/s (the default model error).
RATE_SIGMA = 10.0 * 0.005


def _rate_run(det: TwinRate, drift: float, seconds: float, seed: int,
              twin_error: float = 0.0) -> tuple[list[Verdict], np.ndarray]:
    """Steady motion at 10 deg/s; the twin runs ``twin_error`` (fraction) fast; the reading
    drifts at ``drift`` deg/s from the start. Returns the verdicts and the biases."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(seconds / DT)) * DT
    true = 10.0 + 10.0 * t
    twin = 10.0 + 10.0 * (1.0 + twin_error) * t
    bias = drift * t
    reading = true + bias + SIGMA * rng.standard_normal(t.size)
    verdicts = [det.update(Observation(float(ti), float(x), twin=float(w),
                                       twin_rate_sigma=RATE_SIGMA))
                for ti, x, w in zip(t, reading, twin, strict=True)]
    return verdicts, bias


def _rate_detector() -> TwinRate:
    return TwinRate(SIGMA, (50, 200), DT, 5.0)


def test_twin_rate_no_false_alarm_with_a_twin_off_by_its_stated_error() -> None:
    # A twin 0.3 % off in rate (what the built-in scenarios show) and noise, over 500 s of
    # steady motion in 1 s strokes of comparable samples: no fault.
    det = _rate_detector()
    for seed in range(50):
        verdicts, _ = _rate_run(det, 0.0, 10.0, seed, twin_error=0.003 * (-1) ** seed)
        assert Verdict.FAULT not in verdicts
        assert verdicts[-1] == Verdict.OK
        det.update(Observation(0.0, 0.0, twin_rate_sigma=math.inf))  # a rest between strokes


@pytest.mark.parametrize(("drift", "max_bias"), [(0.3, 0.6), (1.0, 0.4), (5.0, 0.6)])
def test_twin_rate_catches_a_drift_in_motion_early(drift: float, max_bias: float) -> None:
    det = _rate_detector()
    for _ in range(300):  # 3 s of healthy steady motion first: the windows are full
        det.update(Observation(0.0, 0.0, twin=0.0, twin_rate_sigma=RATE_SIGMA))
    onsets: list[float] = []
    original = det.update

    def update(obs: Observation) -> Verdict:
        verdict = original(obs)
        onsets.append(det.onset)
        return verdict

    det.update = update  # type: ignore[method-assign]
    verdicts, bias = _rate_run(det, drift, 10.0, 3)
    first = verdicts.index(Verdict.FAULT)
    assert abs(bias[first]) < max_bias
    assert onsets[first] <= first * DT  # the onset estimate is not after the detection


def test_twin_rate_has_no_opinion_outside_steady_motion() -> None:
    det = _rate_detector()
    far = [det.update(Observation(i * DT, 50.0 + i, twin=0.0, twin_rate_sigma=math.inf))
           for i in range(300)]
    assert set(far) == {Verdict.IDLE}
    # back in steady motion: no verdict until the short window is full again
    back = [det.update(Observation(i * DT, 0.0, twin=0.0, twin_rate_sigma=RATE_SIGMA))
            for i in range(50)]
    assert set(back[:49]) == {Verdict.IDLE} and back[49] == Verdict.OK
