"""The deposition's FFT convolution and flow wander against scipy.signal, bit for bit.

crackfill.sim.deposition does not import scipy.signal (its import is half a second of every
``crackfill run``); its own convolution and recursion must give exactly what
``scipy.signal.fftconvolve`` and ``scipy.signal.lfilter`` gave, so every figure of a run
stays the same.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from scipy import signal

from crackfill.sim import deposition


@pytest.mark.parametrize("seed", range(6))
def test_convolution_is_fftconvolve_to_the_bit(seed):
    rng = np.random.default_rng(seed)
    for _ in range(20):
        image = rng.random(tuple(rng.integers(2, 90, 2)))
        image[rng.random(image.shape) < 0.5] = 0.0          # sparse, as the landed volume
        radius = rng.uniform(0.3, 25.0)
        for kernel in (deposition._disc_kernel(radius), rng.random(tuple(rng.integers(1, 40, 2)))):
            ours = deposition._convolve_full(image, kernel)
            theirs = signal.fftconvolve(image, kernel, mode="full")
            assert ours.shape == theirs.shape
            assert ours.dtype == theirs.dtype
            assert np.array_equal(ours, theirs)
            # laid out alike: numpy sums a strided view in another order (other bits)
            assert ours.flags.c_contiguous
            assert ours.sum() == theirs.sum()


@pytest.mark.parametrize("shapes", [((1, 7), (5, 3)), ((6, 1), (4, 9)), ((1, 1), (3, 3)),
                                    ((1, 5), (4, 1)), ((8, 9), (1, 1))])
def test_convolution_with_length_one_axes_is_fftconvolve(shapes):
    rng = np.random.default_rng(7)
    image, kernel = rng.random(shapes[0]), rng.random(shapes[1])
    ours = deposition._convolve_full(image, kernel)
    theirs = signal.fftconvolve(image, kernel, mode="full")
    assert ours.shape == theirs.shape
    assert np.array_equal(ours, theirs)


@pytest.mark.parametrize("seed", range(4))
def test_ar1_recursion_is_lfilter_to_the_bit(seed):
    rng = np.random.default_rng(seed)
    for n in (1, 2, 3, 50, 20_000):
        noise = rng.standard_normal(n)
        for a in (0.0, rng.uniform(0.5, 0.999), math.exp(-0.002 / 1.0), math.exp(-0.002 / 2.0)):
            theirs = np.concatenate(
                [[noise[0]], signal.lfilter([math.sqrt(1.0 - a * a)], [1.0, -a], noise[1:],
                                            zi=[a * noise[0]])[0]])
            ours = deposition._ar1(noise, a)
            assert ours.shape == theirs.shape
            assert np.array_equal(ours, theirs)


def test_wander_draws_the_same_as_before():
    n, dt, cv, tau = 5000, 0.002, 0.03, 1.0
    ours = deposition._wander(n, dt, cv, tau, np.random.default_rng(3))
    a = math.exp(-dt / tau)
    noise = np.random.default_rng(3).standard_normal(n)
    x = signal.lfilter([math.sqrt(1.0 - a * a)], [1.0, -a], noise[1:], zi=[a * noise[0]])[0]
    theirs = np.clip(1.0 + cv * np.concatenate([[noise[0]], x]), 0.0, None)
    assert np.array_equal(ours, theirs)


def test_the_run_does_not_import_scipy_signal():
    code = ("import sys\n"
            "import crackfill.workflow, crackfill.report.run_report, crackfill.sim.deposition\n"
            "print(sorted(m for m in sys.modules if m == 'scipy.signal'))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"
