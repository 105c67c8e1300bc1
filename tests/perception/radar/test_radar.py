"""RadarSimulator end to end: analytic cells, aliasing, labels, and detection vs signal fidelity."""

import math
from dataclasses import replace

import numpy as np
import pytest

from perception.radar import PointTarget, RadarSimulator, SceneConfig, VehicleTarget
from perception.sensors import RDL, SRR
from perception.types import Part, PointCloud

QUIET = SceneConfig(clutter_density_per_m2=0.0, double_bounce_points=0)
V = 20 / 3.6


def _strongest(pc):
    return int(np.argmax(pc.snr))


@pytest.mark.parametrize("fidelity", ["signal", "detection"])
@pytest.mark.parametrize("r, v, az_deg", [(8.0, -3.0, 10.0), (15.3, 2.2, -25.0)])
def test_point_target_lands_in_its_cells(fidelity, r, v, az_deg):
    az = math.radians(az_deg)
    x, y = r * math.cos(az), r * math.sin(az)
    # velocity along the line of sight (receding positive)
    tgt = PointTarget(x, y, vx=v * math.cos(az), vy=v * math.sin(az), rcs_dbsm=10.0)
    pc = RadarSimulator(RDL, fidelity, seed=0, scene=QUIET).scan([tgt])
    assert isinstance(pc, PointCloud) and len(pc) >= 1
    i = _strongest(pc)
    # the sensor is 0.3 m above the road, the point target at 0.5 m: slant range
    r_slant = math.hypot(r, 0.2)
    assert abs(pc.range[i] - r_slant) <= RDL.range_resolution_m
    assert abs(pc.doppler[i] - v * r / r_slant) <= RDL.doppler_resolution_mps
    assert abs(pc.azimuth[i] - az) <= math.radians(1.0)
    assert pc.object_id[i] == 0 and pc.part[i] == Part.BODY


@pytest.mark.parametrize("fidelity", ["signal", "detection"])
def test_radial_velocity_beyond_vmax_aliases(fidelity):
    vmax = RDL.max_unambiguous_velocity_mps
    v = vmax + 3.0
    pc = RadarSimulator(RDL, fidelity, seed=0, scene=QUIET).scan([PointTarget(10.0, 0.0, vx=v, rcs_dbsm=10.0)])
    i = _strongest(pc)
    v_slant = v * 10.0 / math.hypot(10.0, 0.2)
    assert pc.doppler[i] == pytest.approx(v_slant - 2 * vmax, abs=RDL.doppler_resolution_mps)


@pytest.mark.parametrize("fidelity", ["signal", "detection"])
def test_passing_car_wheel_detections_span_zero_to_twice_the_body_velocity(fidelity):
    sim = RadarSimulator(RDL, fidelity, seed=1, scene=QUIET)
    pc = sim.scan([VehicleTarget(8.0, 2.5, math.pi, V)])
    wheel = pc.part == Part.WHEEL
    body = pc.part == Part.BODY
    assert wheel.sum() > 20 and body.sum() > 3
    vb = np.median(pc.doppler[body])  # approaching: negative
    assert vb < 0
    ratio = pc.doppler[wheel] / vb
    assert ratio.min() > -0.15 and ratio.max() < 2.15
    assert ratio.max() - ratio.min() > 1.5  # the micro-Doppler spread is visible


@pytest.mark.parametrize("fidelity", ["signal", "detection"])
def test_positions_of_car_detections_lie_on_the_car(fidelity):
    pc = RadarSimulator(RDL, fidelity, seed=2, scene=QUIET).scan([VehicleTarget(8.0, 2.5, math.pi, V)])
    car = pc.object_id == 0
    # the box plus the 0.3 m scattering layer and azimuth noise (a weak point at SNR ~1 may err by
    # ~3 deg, 0.5 m at 9 m): nearly all inside 0.6 m, every one inside 1.2 m
    dx, dy = np.abs(pc.x[car] - 8.0) - 2.25, np.abs(pc.y[car] - 2.5) - 0.9
    assert car.sum() > 50
    assert np.mean((dx < 0.6) & (dy < 0.6)) > 0.98
    assert np.all(dx < 1.2) and np.all(dy < 1.2)


def test_srr_fuses_four_corner_sensors_into_the_rear_axle_frame():
    sim = RadarSimulator(SRR, "detection", seed=0, scene=QUIET)
    behind = sim.scan([PointTarget(-10.0, 0.0, rcs_dbsm=10.0)])
    ahead = sim.scan([PointTarget(15.0, 0.0, rcs_dbsm=10.0)])
    seen_by = lambda pc: set(pc.sensor[pc.object_id == 0].tolist())  # noqa: E731 (false alarms come from all)
    assert seen_by(behind) and seen_by(behind) <= {2, 3}
    assert seen_by(ahead) and seen_by(ahead) <= {0, 1}
    i = _strongest(ahead)
    assert ahead.x[i] == pytest.approx(15.0, abs=0.7) and ahead.y[i] == pytest.approx(0.0, abs=0.7)


def test_same_seed_same_frames():
    a = RadarSimulator(RDL, "detection", seed=5).scan([VehicleTarget(8.0, 2.5, math.pi, V)])
    b = RadarSimulator(RDL, "detection", seed=5).scan([VehicleTarget(8.0, 2.5, math.pi, V)])
    c = RadarSimulator(RDL, "detection", seed=6).scan([VehicleTarget(8.0, 2.5, math.pi, V)])
    assert np.array_equal(a.data, b.data) and not np.array_equal(a.data, c.data)


def test_every_srr_sensor_sees_targets_given_as_an_iterator():
    cars = [VehicleTarget(8.0, 2.5, math.pi, V), VehicleTarget(-9.0, -2.0, 0.0, V)]
    listed = RadarSimulator(SRR, "detection", seed=3).scan(cars)
    streamed = RadarSimulator(SRR, "detection", seed=3).scan(iter(cars))
    assert np.array_equal(listed.data, streamed.data)
    assert set(listed.sensor[listed.object_id >= 0].tolist()) >= {0, 2}  # the car ahead and the one behind
    with pytest.raises(TypeError, match="PointTarget or VehicleTarget"):
        RadarSimulator(SRR, "detection", seed=3).scan([cars[0], (1.0, 2.0)])


def test_the_one_call_frame_checks_its_shapes():
    from perception.radar.cube import LinkBudget
    from perception.radar.detection import mounts_points

    rng = np.random.default_rng(0)
    rows, ego = np.zeros((4, 1, 9)), np.zeros((4, 2))  # four mounts: the SRR's
    for bad_rows, bad_ego, name in ((np.zeros((3, 1, 9)), ego, "rows"), (np.zeros((4, 1, 8)), ego, "rows"),
                                    (rows, np.zeros((3, 2)), "ego")):
        with pytest.raises(ValueError, match=name):
            mounts_points(SRR, SceneConfig(), bad_rows, bad_ego, LinkBudget(), rng, 1e-5)
    with pytest.raises(ValueError, match="rows"):
        mounts_points(RDL, SceneConfig(), rows, ego, LinkBudget(), rng, 1e-5)  # the RDL has one mount


def test_noise_only_false_alarms_match_the_design_rate():
    # detection fidelity: Poisson(Pfa x cells) false alarms
    sim = RadarSimulator(RDL, "detection", seed=0, scene=QUIET)
    counts = [len(sim.scan([])) for _ in range(200)]
    assert np.mean(counts) == pytest.approx(1e-5 * 256 * 512, rel=0.25)


def test_detection_fidelity_is_calibrated_against_the_signal_chain():
    """Same scenes, both fidelities, each set-up's default processing (RDL: every CFAR cell):
    per-frame counts within 15 % (measured 1-8 %), wheel share within 0.05, Doppler spread within 0.5 m/s; the
    car's median reported SNR and RCS within 1.5 dB (the CFAR's SNR: a near car's own returns raise its noise
    estimate by ~25 dB, which a thermal-noise SNR would miss)."""
    def stats(fidelity, d, frames):
        sim = RadarSimulator(RDL, fidelity, seed=3)
        out = []
        for _ in range(frames):
            pc = sim.scan([VehicleTarget(d, 2.5, math.pi, V)])
            car = pc.object_id == 0
            out.append((len(pc), np.mean(pc.part[car] == Part.WHEEL), np.ptp(pc.doppler[car]),
                        np.median(pc.snr[car]), np.median(pc.rcs[car])))
        return np.mean(out, axis=0)

    for d in (4.0, 9.0, 13.0):
        n_s, w_s, s_s, snr_s, rcs_s = stats("signal", d, 2)
        n_d, w_d, s_d, snr_d, rcs_d = stats("detection", d, 6)
        assert n_d == pytest.approx(n_s, rel=0.15), (d, n_d, n_s)
        assert abs(w_d - w_s) < 0.05, d
        assert abs(s_d - s_s) < 0.5, d
        assert abs(snr_d - snr_s) < 1.5, (d, snr_d, snr_s)
        assert abs(rcs_d - rcs_s) < 1.5, (d, rcs_d, rcs_s)


def test_srr_detection_fidelity_reports_the_signal_chains_snr():
    """The series radar's short peak list: the car's median SNR and RCS within 3 dB of the signal chain's."""
    def medians(fidelity, frames):
        # pooled over seeds: a frame lists only ~8 car detections, whose median RCS alone spreads by +-4 dB
        snr, rcs = [], []
        for seed in (5, 6, 7):
            sim = RadarSimulator(SRR, fidelity, seed=seed)
            for k in range(frames):
                pc = sim.scan([VehicleTarget(8.0, 3.0, math.pi, V)], t=0.05 * k)
                car = pc.object_id == 0
                snr += list(pc.snr[car])
                rcs += list(pc.rcs[car])
        return np.median(snr), np.median(rcs)

    snr_s, rcs_s = medians("signal", 3)
    snr_d, rcs_d = medians("detection", 12)
    assert abs(snr_d - snr_s) < 3.0, (snr_d, snr_s)
    assert abs(rcs_d - rcs_s) < 3.0, (rcs_d, rcs_s)


def test_false_alarms_report_the_snr_of_the_signal_chains():
    """Noise only: the signal chain's false alarms report alpha x (noise estimate) or a little more; the
    detection fidelity's reported SNRs match theirs (median within 0.5 dB, minimum within 0.5 dB)."""
    def snrs(fidelity, frames):
        sim = RadarSimulator(RDL, fidelity, seed=0, scene=QUIET)
        return np.concatenate([sim.scan([]).snr for _ in range(frames)])

    sig, det = snrs("signal", 24), snrs("detection", 60)
    assert len(sig) >= 10 and len(det) >= 30
    assert abs(np.median(det) - np.median(sig)) < 0.5, (np.median(det), np.median(sig))
    assert abs(det.min() - sig.min()) < 0.5, (det.min(), sig.min())


def test_bad_arguments():
    with pytest.raises(ValueError, match="fidelity"):
        RadarSimulator(RDL, "cartoon")
    with pytest.raises(TypeError, match="sensor"):
        RadarSimulator("rdl")
    small = replace(RDL, n_samples=64)
    assert RadarSimulator(small, "detection").scan([]).t == 0.0


@pytest.mark.parametrize("fidelity", ["signal", "detection"])
def test_double_bounce_ghost_detected_at_twice_the_range_and_doppler(fidelity):
    cfg = SceneConfig(clutter_density_per_m2=0.0, double_bounce_points=5, double_bounce_db=0.0)
    pc = RadarSimulator(RDL, fidelity, seed=4, scene=cfg).scan([VehicleTarget(6.0, 0.0, math.pi, V)])
    ghost, body = pc.part == Part.GHOST, pc.part == Part.BODY
    assert ghost.any() and body.any()
    r_front = math.hypot(6.0 - 2.25, 0.2)  # the car's front face; scatterers lie up to 0.3 m deeper
    assert 2 * r_front - 0.15 <= np.median(pc.range[ghost]) <= 2 * (r_front + 0.3) + 0.15
    assert np.median(pc.doppler[ghost]) == pytest.approx(2 * np.median(pc.doppler[body]), abs=0.3)
    assert np.all(np.abs(pc.azimuth[ghost]) < math.radians(15))  # same direction as the car


def test_mirror_ghost_detected_behind_the_reflecting_line():
    cfg = SceneConfig(clutter_density_per_m2=0.0, double_bounce_points=0, mirror_line_y=4.0, mirror_reflection_db=-3.0)
    pc = RadarSimulator(RDL, "detection", seed=4, scene=cfg).scan([VehicleTarget(10.0, 1.5, math.pi, V)])
    ghost = pc.part == Part.GHOST
    assert ghost.sum() > 5
    assert np.median(pc.y[ghost]) == pytest.approx(8.0 - 1.5, abs=0.8)  # the image of the car at y = 2*4 - 1.5
