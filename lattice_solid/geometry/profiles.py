"""Fault profiles: the height h(s) of a fault surface above its mean plane, as a function of the
coordinate s along the shear direction (x).

A profile is sampled at ``n`` equally spaced points s_k = k L / n over one period L and is the
periodic piecewise-linear interpolant of its samples, so a fault cut along it is exactly the
polyline through (s_k, h_k) (``FaultProfile.polyline``), and it closes on itself across a
periodic box.

- ``flat``: h = 0.
- ``sine``: h = amplitude sin(2 pi s / wavelength) (``amplitude`` the peak height).
- ``self-affine``: a random fractal of Hurst exponent H in (0, 1) by spectral synthesis: the
  Fourier coefficients c_m (wavenumber k_m = 2 pi m / L, m = 1 .. n/2 - 1) are complex Gaussian
  with E|c_m|^2 proportional to k_m^-(1 + 2H), the power spectrum of a 1D self-affine profile
  (h(lambda s) ~ lambda^H h(s)); c_0 = 0 and the Nyquist term is left out, so h is real with zero
  mean; then h is scaled to the RMS height ``amplitude``.  ``seed`` seeds numpy's default_rng.
  Each periodogram ordinate |c_m|^2 is then the expected power times an Exp(1) variable, the
  fact the spectral-slope test uses for its tolerance.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PROFILES = ("flat", "sine", "self-affine")


def self_affine_spectrum(n: int, length: float, hurst: float, rng: np.random.Generator) -> np.ndarray:
    """The n samples over ``length`` of a zero-mean self-affine profile of unit RMS height."""
    m = np.arange(1, n // 2)
    k = 2.0 * np.pi * m / length
    power = k ** -(1.0 + 2.0 * hurst)
    c = np.zeros(n // 2 + 1, complex)
    c[m] = np.sqrt(power / 2.0) * (rng.standard_normal(len(m)) + 1j * rng.standard_normal(len(m)))
    h = np.fft.irfft(c, n)
    return h / np.sqrt(np.mean(h * h))


@dataclass(frozen=True)
class FaultProfile:
    """A sampled periodic profile: heights ``h`` (n,) at s_k = k * length / n."""

    h: np.ndarray
    length: float

    @classmethod
    def make(cls, profile: str, length: float, n: int, amplitude: float = 0.0, wavelength: float | None = None,
             hurst: float | None = None, seed: int = 0) -> "FaultProfile":
        s = np.arange(n) * (length / n)
        if profile == "flat":
            h = np.zeros(n)
        elif profile == "sine":
            h = amplitude * np.sin(2.0 * np.pi * s / wavelength)
        elif profile == "self-affine":
            h = amplitude * self_affine_spectrum(n, length, hurst, np.random.default_rng(seed))
        else:
            raise ValueError(f"profile {profile!r}: must be one of {PROFILES}")
        return cls(np.asarray(h, float), float(length))

    @property
    def spacing(self) -> float:
        return self.length / len(self.h)

    def height(self, s) -> np.ndarray:
        """h at ``s`` (any values: the profile is periodic), by linear interpolation of the samples."""
        n = len(self.h)
        u = np.mod(np.asarray(s, float), self.length) / self.spacing
        k = np.minimum(np.floor(u).astype(np.int64), n - 1)
        w = u - k
        return (1.0 - w) * self.h[k] + w * self.h[(k + 1) % n]

    def polyline(self, periods: int = 1, start: int = 0) -> np.ndarray:
        """The profile's vertices (s, h) over ``periods`` periods from period ``start`` (closing
        vertex included)."""
        n = len(self.h)
        idx = np.arange(start * n, (start + periods) * n + 1)
        return np.stack([idx * self.spacing, self.h[idx % n]], axis=1)


def spectral_slope(h: np.ndarray, length: float, m_max: int | None = None) -> float:
    """The least-squares slope of log(periodogram) against log(k) over m = 1 .. m_max (default
    n/2 - 1): -(1 + 2H) for a self-affine profile of Hurst exponent H."""
    n = len(h)
    c = np.fft.rfft(h)
    m = np.arange(1, (m_max or n // 2 - 1) + 1)
    k = 2.0 * np.pi * m / length
    return float(np.polyfit(np.log(k), np.log(np.abs(c[m]) ** 2), 1)[0])
