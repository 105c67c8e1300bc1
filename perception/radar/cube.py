"""IF cube synthesis: every scatterer's beat signal over (samples, chirps, virtual antennas), plus thermal noise.

For a scatterer at path range R(t) (one-way equivalent), azimuth theta:
  s[n, m, k] = a exp(j 2 pi f_b n / fs) exp(j (phi0 + 4 pi R(t_m) f_start / c)) exp(j pi k sin theta)
with f_b = 2 S R / c (the convention `perception.radar.dsp` processes). The
cube is built as complex matrix products per block of chirps,
(N x samples)^T @ (N x chirps*antennas): the slow-time phase uses the exact
range of every chirp (wheel rotation and Doppler during the CPI), the fast-time
frequency the block's mid range plus a first-order term in the range change
inside the block (so range migration over the CPI stays smooth).
Amplitudes come from the radar equation, normalised so the noise has unit
variance per complex sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from perception.scene import Scatterers
from perception.sensors import SPEED_OF_LIGHT, RadarSensor

BOLTZMANN = 1.380649e-23


@dataclass(frozen=True)
class LinkBudget:
    """Radar-equation parameters (all [EST]; typical 77 GHz MMIC front ends)."""

    tx_power_dbm: float = 12.0
    antenna_gain_dbi: float = 15.0  # each of transmit and receive, at boresight
    noise_figure_db: float = 12.0
    system_loss_db: float = 3.0
    temperature_k: float = 290.0

    def noise_power_w(self, sensor: RadarSensor) -> float:
        """Thermal noise power per complex sample (bandwidth = the complex sampling rate)."""
        return BOLTZMANN * self.temperature_k * sensor.sample_rate_hz * 10 ** (self.noise_figure_db / 10)

    def amplitude(self, sensor: RadarSensor, rcs_amplitude: np.ndarray, path_range: np.ndarray,
                  azimuth: np.ndarray) -> np.ndarray:
        """Per-sample signal amplitude relative to the noise std: sqrt(P_r / P_noise).

        P_r = P_t G_t G_r lambda^2 sigma / ((4 pi)^3 R^4 L), with a cos(theta) element pattern
        on each way (amplitude cos(theta)); zero outside +-90 deg.
        """
        pt = 10 ** ((self.tx_power_dbm - 30) / 10)
        g = 10 ** (self.antenna_gain_dbi / 10)
        k = pt * g * g * sensor.wavelength_m ** 2 / ((4 * math.pi) ** 3 * 10 ** (self.system_loss_db / 10))
        pattern = np.clip(np.cos(azimuth), 0.0, None)
        return rcs_amplitude * pattern * np.sqrt(k / self.noise_power_w(sensor)) / np.maximum(path_range, 0.1) ** 2


def chirp_times(sensor: RadarSensor) -> np.ndarray:
    return np.arange(sensor.n_chirps) * sensor.chirp_repetition_s


def synthesize_cube(sensor: RadarSensor, sc: Scatterers, link: LinkBudget, rng: np.random.Generator,
                    t0: float = 0.0, sensor_z: float = 0.0, block_chirps: int = 32,
                    noise: bool = True) -> np.ndarray:
    """(n_samples, n_chirps, n_virtual) complex64 cube, noise std 1 per complex sample."""
    ns, nm, nk = sensor.n_samples, sensor.n_chirps, sensor.n_virtual
    cube = np.empty((ns, nm, nk), dtype=np.complex64)
    if noise:
        cube.real = rng.standard_normal(cube.shape, dtype=np.float32)
        cube.imag = rng.standard_normal(cube.shape, dtype=np.float32)
        cube *= np.float32(math.sqrt(0.5))
    else:
        cube[:] = 0
    if len(sc) == 0:
        return cube
    # the chirp starts at the start frequency; with the fast-time sweep the phase progresses at the
    # centre frequency on average, the one the Doppler axis uses
    lam = SPEED_OF_LIGHT / sensor.start_frequency_hz
    tm = t0 + chirp_times(sensor)
    r_all = sc.ranges(tm, sensor_z)  # (N, M) path ranges of every chirp
    az = sc.azimuth(t0 + 0.5 * sensor.cpi_s)
    amp = link.amplitude(sensor, sc.amplitude, r_all[:, nm // 2], az).astype(np.float32)
    keep = amp > 0
    r_all, az, amp, phase0 = r_all[keep], az[keep], amp[keep], sc.phase[keep]
    if len(amp) == 0:
        return cube
    ant = np.exp(1j * np.pi * np.arange(nk)[None, :] * np.sin(az)[:, None]).astype(np.complex64)  # (N, K)
    slow = (amp[:, None] * np.exp(1j * (phase0[:, None] + 4 * np.pi / lam * r_all))).astype(np.complex64)  # (N, M)
    n = np.arange(ns)
    beat = 2.0 * sensor.slope_hz_per_s / SPEED_OF_LIGHT / sensor.sample_rate_hz  # cycles per sample per metre
    for b0 in range(0, nm, block_chirps):
        b1 = min(b0 + block_chirps, nm)
        r_mid = r_all[:, (b0 + b1) // 2]
        fast = np.exp(2j * np.pi * beat * r_mid[:, None] * n[None, :]).astype(np.complex64)  # (N, ns)
        b = slow[:, b0:b1, None] * ant[:, None, :]  # (N, Bc, K)
        # first-order correction of the beat frequency for the range change inside the block
        # (exp(j x) ~ 1 + j x, |x| < 0.1 rad): keeps range migration smooth across blocks
        dr = (r_all[:, b0:b1] - r_mid[:, None]).astype(np.float32)
        fast_n = fast * (2j * np.pi * beat * n[None, :]).astype(np.complex64)
        cube[:, b0:b1, :] += (fast.T @ b.reshape(len(amp), -1)
                              + fast_n.T @ (b * dr[:, :, None]).reshape(len(amp), -1)).reshape(ns, b1 - b0, nk)
    return cube
