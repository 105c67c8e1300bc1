"""Radar presets against the numbers of ../shared/REFERENCE.md ("Sensors") and FMCW physics."""

import dataclasses
import math

import numpy as np
import pytest

from perception.sensors import RDL, SENSORS, SRR, SPEED_OF_LIGHT, Mount, RadarSensor, get_sensor

C = 299_792_458.0


def rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


# --- RDL (INRAS RadarLog) ---------------------------------------------------------------

def test_speed_of_light_is_exact():
    assert SPEED_OF_LIGHT == C


def test_rdl_range_resolution_is_c_over_2b():
    assert RDL.range_resolution_m == pytest.approx(C / (2 * 1.5e9), rel=1e-12)
    assert RDL.range_resolution_m == pytest.approx(0.10, abs=0.001)


def test_rdl_chirp_duration_and_max_range():
    # 256 complex samples at 5 MS/s: a 51.2 us chirp.
    assert RDL.chirp_duration_s == pytest.approx(51.2e-6, rel=1e-12)
    # Complex sampling: max beat frequency fs -> R = fs c / (2 S) = N c / (2 B) = 25.6 m.
    assert RDL.max_range_m == pytest.approx(256 * C / (2 * 1.5e9), rel=1e-9)
    assert RDL.max_range_m == pytest.approx(25.6, abs=0.05)
    # REFERENCE.md: "max range 25 m"
    assert 25.0 <= RDL.max_range_m < 26.0


def test_rdl_max_range_is_n_range_bins():
    assert RDL.max_range_m / RDL.range_resolution_m == pytest.approx(RDL.n_samples, rel=1e-9)


def test_rdl_cpi_and_cycle_time():
    assert RDL.cpi_s == pytest.approx(512 * 60e-6, rel=1e-12)
    assert RDL.cpi_s == pytest.approx(30.72e-3, rel=1e-9)
    assert RDL.cycle_time_s == pytest.approx(30.72e-3, rel=1e-9)


def test_rdl_carrier_is_band_centre():
    # 76-77.5 GHz sweep
    assert RDL.carrier_hz == pytest.approx(76.75e9, rel=1e-12)
    assert RDL.wavelength_m == pytest.approx(C / 76.75e9, rel=1e-12)
    assert 3.8e-3 < RDL.wavelength_m < 4.0e-3


def test_rdl_doppler_resolution():
    lam = C / 76.75e9
    assert RDL.doppler_resolution_mps == pytest.approx(lam / (2 * 512 * 60e-6), rel=1e-9)
    assert rel(RDL.doppler_resolution_mps, 0.064) < 0.02


def test_rdl_unambiguous_velocity():
    lam = C / 76.75e9
    assert RDL.max_unambiguous_velocity_mps == pytest.approx(lam / (4 * 60e-6), rel=1e-9)
    assert rel(RDL.max_unambiguous_velocity_mps, 16.3) < 0.02


def test_rdl_velocity_bins_span_the_unambiguous_interval():
    # M Doppler bins of width dv cover the full interval [-vmax, +vmax).
    span = RDL.n_chirps * RDL.doppler_resolution_mps
    assert span == pytest.approx(2 * RDL.max_unambiguous_velocity_mps, rel=1e-9)


def test_rdl_wheel_tops_alias_above_29_kmh():
    # Wheel tops move at 2 v: they leave the unambiguous interval above v = vmax / 2 ~ 8.1 m/s ~ 29 km/h.
    assert 2 * 8.1 == pytest.approx(RDL.max_unambiguous_velocity_mps, rel=0.02)
    v_alias = RDL.max_unambiguous_velocity_mps / 2
    assert v_alias * 3.6 == pytest.approx(29.0, abs=0.6)


def test_rdl_array_and_mounting():
    assert RDL.n_virtual == 16
    assert RDL.azimuth_accuracy_deg == pytest.approx(0.12)
    assert len(RDL.mounts) == 1
    assert RDL.mounts[0].z == pytest.approx(0.3)


# --- SRR (series short range, four corners) ------------------------------------------

def test_srr_range_resolution():
    assert SRR.range_resolution_m == pytest.approx(0.63, abs=0.005)


def test_srr_cycle_time():
    assert SRR.cycle_time_s == pytest.approx(0.050, rel=1e-12)
    # The chirp sequence itself must fit into one measurement cycle.
    assert SRR.cpi_s <= SRR.cycle_time_s


def test_srr_carrier_77ghz():
    assert SRR.carrier_hz == pytest.approx(77e9, rel=1e-9)


def test_srr_doppler_resolution():
    # 0.34 km/h = 0.094 m/s
    assert rel(SRR.doppler_resolution_mps, 0.094) < 0.02
    assert rel(SRR.doppler_resolution_mps * 3.6, 0.34) < 0.02


def test_srr_unambiguous_velocity_300_kmh():
    assert rel(SRR.max_unambiguous_velocity_mps * 3.6, 300.0) < 0.02


def test_srr_max_range_about_100_m():
    assert SRR.max_range_m == pytest.approx(100.0, rel=0.05)


def test_srr_accuracy_and_fov():
    assert SRR.fov_half_deg == pytest.approx(90.0)
    assert SRR.fov_half_rad == pytest.approx(math.pi / 2)
    assert SRR.azimuth_accuracy_deg == pytest.approx(1.3)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def test_srr_four_mounts_cover_360_degrees():
    assert len(SRR.mounts) == 4
    far = 1.0e4  # m from the fusion origin
    phi = np.radians(np.arange(360.0))
    px, py = far * np.cos(phi), far * np.sin(phi)
    covered = np.zeros(phi.shape, dtype=bool)
    for m in SRR.mounts:
        ang = np.arctan2(py - m.y, px - m.x)
        covered |= np.abs(_wrap(ang - m.yaw)) <= SRR.fov_half_rad + 1e-9
    assert covered.all(), f"uncovered azimuths (deg): {np.degrees(phi[~covered])}"


def test_srr_mounts_are_at_the_four_corners():
    quadrants = {(math.copysign(1, m.x - 1.35), math.copysign(1, m.y)) for m in SRR.mounts}
    assert len(quadrants) == 4
    for m in SRR.mounts:
        # boresight points outwards, diagonally away from the car
        assert math.copysign(1, math.cos(m.yaw)) == math.copysign(1, m.x - 1.35)
        assert math.copysign(1, math.sin(m.yaw)) == math.copysign(1, m.y)


def test_srr_frame_origin_is_rear_axle():
    # 4.5 m car, 0.9 m rear overhang: rear axle 4.5/2 - 0.9 = 1.35 m behind the box centre.
    assert SRR.frame_origin_x(4.5) == pytest.approx(-1.35)
    assert RDL.frame_origin_x(4.5) == pytest.approx(2.25)


# --- registry and validation ------------------------------------------------------------

def test_get_sensor_known():
    assert get_sensor("rdl") is RDL
    assert get_sensor("srr") is SRR
    assert set(SENSORS) == {"rdl", "srr"}


def test_get_sensor_unknown_lists_known_names():
    with pytest.raises(ValueError) as exc:
        get_sensor("xyz")
    msg = str(exc.value)
    assert "xyz" in msg
    assert "rdl" in msg and "srr" in msg


@pytest.mark.parametrize(
    "field, value",
    [
        ("bandwidth_hz", 0.0),
        ("bandwidth_hz", -1.0e9),
        ("sample_rate_hz", 0.0),
        ("chirp_repetition_s", 0.0),
        ("start_frequency_hz", 0.0),
        ("n_chirps", 0),
        ("n_samples", 0),
        ("n_tx", 0),
        ("n_rx", 0),
        ("fov_half_deg", 200.0),
        ("fov_half_deg", 0.0),
    ],
)
def test_invalid_sensor_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(RDL, **{field: value})


def test_sensor_without_mounts_rejected():
    with pytest.raises(ValueError, match="mounts"):
        dataclasses.replace(RDL, mounts=())
    for bad in (5, "front", [SRR.mounts[0], (0.0, 0.0, 0.0)]):
        with pytest.raises(TypeError, match="mounts"):
            dataclasses.replace(RDL, mounts=bad)


def test_mounts_given_as_a_list_are_frozen_as_a_tuple():
    # the simulator caches per sensor object: a list changed later must not change a sensor in use
    mounts = list(SRR.mounts)
    s = dataclasses.replace(SRR, mounts=mounts)
    mounts.pop()
    assert s.mounts == SRR.mounts and isinstance(s.mounts, tuple)


def test_replace_keeps_derived_quantities_consistent():
    s = dataclasses.replace(RDL, bandwidth_hz=3.0e9)
    assert isinstance(s, RadarSensor)
    assert s.range_resolution_m == pytest.approx(RDL.range_resolution_m / 2)
    s2 = dataclasses.replace(RDL, n_chirps=256)
    assert s2.doppler_resolution_mps == pytest.approx(2 * RDL.doppler_resolution_mps, rel=0.01)
    assert s2.cpi_s == pytest.approx(RDL.cpi_s / 2)


def test_sensors_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        RDL.bandwidth_hz = 1.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        Mount(0.0, 0.0, 0.0).x = 1.0  # type: ignore[misc]
