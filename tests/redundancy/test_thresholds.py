"""The detectors' threshold maths without scipy (sva.redundancy.residual), against scipy.

The flat-line probability (an integral of the normal range distribution), the adaptive
Kronrod quadrature it uses and the chi-square upper quantile of the roughness test replaced
scipy's ``quad`` and ``chi2.isf`` so that the firmware does not need scipy for them; here
they are checked against scipy (a test dependency through filterpy) over the ranges the
configuration allows.
"""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
from scipy import integrate
from scipy.stats import chi2, norm

from sva.redundancy.residual import (
    _MA2_INFLATION,
    RoughnessDetector,
    _gamma_q,
    chi2_upper_quantile,
    flat_line_threshold,
    integrate_adaptive,
    range_below_probability,
)

DT = 0.01
#: The bisection of flat_line_threshold stops at this width (6 / 2^30).
BISECTION_STEP = 6.0 / 2**30


def scipy_range_below(w: float, n: int) -> float:
    """The same integral by scipy's quad, at a tolerance that the tiny probabilities need
    (its default absolute 1.5e-8 accepts 2-6 subintervals for a result of 3e-10)."""
    def density(x: float) -> float:
        return float(n * norm.pdf(x) * (norm.cdf(x + w) - norm.cdf(x)) ** (n - 1))

    return float(integrate.quad(density, -10.0, 10.0, limit=500, epsabs=0.0,
                                epsrel=1e-13)[0])


@pytest.mark.parametrize(("w", "n"), [(0.5, 5), (2.0, 31), (1.21, 31), (3.4, 201),
                                      (0.25, 11), (4.0, 501), (3e-5, 3), (6.0, 501)])
def test_range_probability_matches_scipys_quad_at_a_tight_tolerance(w: float, n: int) -> None:
    assert math.isclose(range_below_probability(w, n), scipy_range_below(w, n), rel_tol=1e-12)


@pytest.mark.parametrize("w", [0.01, 0.5, 1.0, 3.0, 7.0])
def test_range_of_two_samples_is_the_closed_form(w: float) -> None:
    # max - min of two N(0, 1) samples is |X1 - X2|, N(0, 2) folded: P(< w) = erf(w / 2)
    assert math.isclose(range_below_probability(w, 2), math.erf(w / 2.0), rel_tol=1e-13)


def test_range_probability_is_zero_without_a_range_and_grows_with_it() -> None:
    assert range_below_probability(0.0, 31) == 0.0
    values = [range_below_probability(w, 31) for w in (0.5, 1.0, 2.0, 4.0)]
    assert values == sorted(values) and values[-1] < 1.0


@pytest.mark.parametrize("n", [3, 11, 31, 101, 301, 501])
@pytest.mark.parametrize("rate", [1e-4, 1e-2, 1.0])
def test_flat_line_threshold_is_where_the_probability_crosses_its_target(
        n: int, rate: float) -> None:
    """The designed window false-alarm probability is met by the threshold and exceeded one
    bisection step above it, by scipy's own count (the windows the configuration allows:
    stuck_window 0.02-5 s at 100 Hz)."""
    target = rate * DT / 3600.0
    w = flat_line_threshold(n, rate, DT)
    assert scipy_range_below(w, n) <= target < scipy_range_below(w + BISECTION_STEP, n)


def test_default_flat_line_threshold_meets_its_rate_to_a_part_in_a_million() -> None:
    """The default configuration (0.3 s window, 1e-4 false alarms per hour): scipy's quad at
    its default tolerance put the window probability 1.9 % off (its threshold 1.21058, this
    one 1.21144 sigma); now the rate is what the configuration says."""
    w = flat_line_threshold(31, 1e-4, DT)
    assert w == pytest.approx(1.2114356, abs=1e-6)
    assert scipy_range_below(w, 31) == pytest.approx(1e-4 * DT / 3600.0, rel=1e-6)


def test_adaptive_quadrature_integrates_a_narrow_peak_and_says_when_it_cannot() -> None:
    peak = integrate_adaptive(lambda x: math.exp(-0.5 * (x / 0.05) ** 2), -10.0, 10.0)
    assert math.isclose(peak, 0.05 * math.sqrt(2.0 * math.pi), rel_tol=1e-12)
    with pytest.raises(ArithmeticError, match="no convergence"):
        integrate_adaptive(lambda x: 1.0 / math.sqrt(abs(x - 0.3)) if x != 0.3 else 0.0,
                           -1.0, 1.0, max_panels=60)


@pytest.mark.parametrize("x", [1e-6, 0.3, 1.0, 2.5, 10.0, 80.0])
def test_upper_incomplete_gamma_closed_forms(x: float) -> None:
    assert math.isclose(_gamma_q(1.0, x), math.exp(-x), rel_tol=1e-13)
    assert math.isclose(_gamma_q(0.5, x), math.erfc(math.sqrt(x)), rel_tol=1e-13)
    assert math.isclose(_gamma_q(3.0, x), math.exp(-x) * (1.0 + x + 0.5 * x * x),
                        rel_tol=1e-13)


#: The roughness test's degrees of freedom: blocks of 3 to 500 samples (0.03-5 s at 100 Hz).
NUS = [b / _MA2_INFLATION for b in (3, 5, 10, 20, 50, 100, 200, 500)]


@pytest.mark.parametrize("nu", NUS)
@pytest.mark.parametrize("p", [1e-15, 1e-12, 5.6e-9, 1e-6, 1e-3, 0.05, 0.5, 0.95])
def test_chi2_upper_quantile_matches_scipy(nu: float, p: float) -> None:
    assert math.isclose(chi2_upper_quantile(p, nu), float(chi2.isf(p, nu)), rel_tol=1e-12)


def test_roughness_threshold_is_the_one_scipy_gave() -> None:
    block = 20  # the default: 0.2 s at 100 Hz
    p = 1e-4 * block * DT / 3600.0
    det = RoughnessDetector(0.1, block, p)
    nu = block / _MA2_INFLATION
    assert math.isclose(det.threshold, float(chi2.isf(p, nu)) / nu, rel_tol=1e-13)


@pytest.mark.parametrize(("p", "nu"), [(0.0, 10.0), (1.0, 10.0), (-1e-3, 10.0), (0.1, 0.0),
                                       (math.nan, 10.0), (0.1, -2.0)])
def test_chi2_upper_quantile_refuses_what_has_none(p: float, nu: float) -> None:
    with pytest.raises(ValueError, match="0 < p < 1 and nu > 0"):
        chi2_upper_quantile(p, nu)


def test_the_detectors_thresholds_import_no_scipy() -> None:
    code = ("import sys, sva.redundancy.residual; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'scipy'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=60).stdout
    assert out.strip() == "[]"
