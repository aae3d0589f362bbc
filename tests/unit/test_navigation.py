"""Navigation sensors (sitl) and the EKF (autopilot.estimation): pure, seeded, fast."""

from __future__ import annotations

import dataclasses
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.estimation.navigation import NavConfig, NavigationSource
from autopilot.records import VehicleState
from sitl.nav_sensors import NavSensorConfig, NavSensors
from sitl.plant import hover_state
from sitl.sensors import SensorParams
from sitl.terrain import Terrain, TerrainParams
from sitl.vio import Vio, VioParams


def _stream(seed: int, steps: int, state: list[float], cfg: NavSensorConfig | None = None) -> list[list]:
    suite = NavSensors((cfg or NavSensorConfig()).seeded(seed), SensorParams())
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=200)
    rx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=200)
    return [[rx.decode(bytearray(m.pack(tx))) for m in suite.messages(tx, state, (0.0, 0.0, 0.0), k * 4000)]
            for k in range(steps)]


def test_sensor_suite_is_seeded_and_sends_imu_every_step_laser_50hz_vio_30hz():
    state = hover_state((1.0, 2.0, 0.0))
    a = _stream(7, 250, state)
    b = _stream(7, 250, state)
    c = _stream(8, 250, state)
    assert [m.xacc for s in a for m in s if m.get_type() == "HIL_SENSOR"] == \
           [m.xacc for s in b for m in s if m.get_type() == "HIL_SENSOR"]
    assert [m.xacc for s in a for m in s if m.get_type() == "HIL_SENSOR"] != \
           [m.xacc for s in c for m in s if m.get_type() == "HIL_SENSOR"]
    kinds = [m.get_type() for s in a for m in s]
    assert kinds.count("HIL_SENSOR") == 250
    assert kinds.count("DISTANCE_SENSOR") == 50
    assert 29 <= kinds.count("ODOMETRY") <= 31
    rng = next(m for s in a for m in s if m.get_type() == "DISTANCE_SENSOR")
    assert rng.orientation == mavlink2.MAV_SENSOR_ROTATION_PITCH_270
    # on its legs the laser reads its clearance (0.13 m, inside its 0.1 m minimum) within its noise
    assert rng.min_distance <= rng.current_distance <= 19, rng.current_distance


def test_laser_reads_height_plus_clearance_along_the_tilted_axis():
    from sitl.rangefinder import Rangefinder, RangefinderParams

    flat = Terrain(TerrainParams(ripple_amplitude_m=0.0))
    tilt = math.radians(40.0)
    down = (math.sin(tilt), 0.0, -math.cos(tilt))
    for c in (0.0, 0.13):
        laser = Rangefinder(RangefinderParams(noise_m=0.0, clearance_m=c), flat)
        r = laser.measure(0.0, (0.0, 0.0, 2.0), down)
        assert abs(r - (2.0 / math.cos(tilt) + c)) < 1e-12, (c, r)
    on_legs = Rangefinder(RangefinderParams(noise_m=0.0), flat).measure(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, -1.0))
    assert abs(on_legs - 0.13) < 1e-12
    flush = Rangefinder(RangefinderParams(noise_m=0.0, clearance_m=0.0), flat)
    assert flush.measure(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, -1.0)) < 0.1   # below the minimum: min - 1 cm


def test_laser_ray_over_flat_ground_is_height_over_cosine_of_tilt():
    t = Terrain(TerrainParams(ripple_amplitude_m=0.0))
    tilt = math.radians(20.0)
    assert t.ray_range_m((0.0, 0.0, 2.0), (math.sin(tilt), 0.0, -math.cos(tilt))) == 2.0 / math.cos(tilt)
    ripples = Terrain(TerrainParams(ripple_amplitude_m=0.05, seed=1))
    hit = ripples.ray_range_m((0.3, 0.1, 2.0), (0.0, 0.0, -1.0))
    assert hit == 2.0 - ripples.height_m(0.3, 0.1)


def test_flight6_timestamp_fault_loses_one_frame_then_stamps_one_frame_old():
    vio = Vio(VioParams(latency_s=0.0, timestamp_fault_s=0.5))
    state = hover_state((0.0, 0.0, 1.0))
    # latency 0: a frame is delivered at the step it was captured
    delivered = [(k * 4000, f) for k in range(250) for f in vio.step(k * 4000, state)]
    assert vio.frames_lost == 1
    before = [t - f.stamp_us for t, f in delivered if t < 500_000]
    after = [t - f.stamp_us for t, f in delivered if t > 500_000]
    assert set(before) == {0}
    assert after and set(after) == {33_333}   # every later stamp is one frame period (1/30 s) old


def _not_converged_fresh(nav: NavigationSource) -> str | None:
    """NavigationSource.not_converged recomputed from ekf.sd() (it caches its covariance test)."""
    c = nav.cfg
    if not nav.ekf.initialised:
        return "estimator not aligned (no visual fix yet)"
    sd = nav.ekf.sd()
    if not nav.vision_ok:
        return "no visual fix (featureless terrain?)"
    if not nav.range_ok:
        return "no rangefinder"
    if max(sd[6], sd[7]) > c.converge_tilt_sd_rad or max(sd[0], sd[1]) > c.converge_pos_sd_m:
        return "estimate not converged"
    if nav._init_us is not None and nav._t_us - nav._init_us < c.converge_min_s * 1e6:
        return "estimator aligning"
    return None


def test_estimator_aligns_on_the_ground_and_rejects_stale_vision_stamps():
    state = hover_state((1.0, 2.0, 0.0))
    nav = NavigationSource(NavConfig(converge_pos_sd_m=0.045))   # a bound P crosses while aligning
    stream = _stream(3, 500, state)
    answers = set()
    for msgs in stream:
        for m in msgs:
            nav.on_message(m)
        answers.add(nav.not_converged())
        assert nav.not_converged() == _not_converged_fresh(nav)
    assert {"estimate not converged", None} <= answers
    est = nav.estimate(2.0)
    assert est is not None
    assert math.hypot(est.pos_enu_m[0] - 1.0, est.pos_enu_m[1] - 2.0) < 0.05
    assert abs(est.pos_enu_m[2]) < 0.05
    assert max(abs(est.euler_rad[0]), abs(est.euler_rad[1])) < math.radians(1.0)
    assert nav.not_converged() is None
    # estimate() builds its VehicleState through the slots (no __init__ call): the same record
    assert type(est) is VehicleState and est == VehicleState(est.t_s, est.pos_enu_m, est.vel_enu_mps,
                                                             est.euler_rad, est.euler_rate_radps)
    with pytest.raises(dataclasses.FrozenInstanceError):
        est.t_s = 0.0   # type: ignore[misc]
    vio = next(m for m in stream[-1] + stream[-2] + stream[-3] + stream[-4] + stream[-5] + stream[-6]
               + stream[-7] + stream[-8] + stream[-9] if m.get_type() == "ODOMETRY")
    vio.time_usec -= 500_000      # flight 53: half a second off the IMU clock
    before = nav.counters.vision_stamp_rejected
    nav.on_message(vio)
    assert nav.counters.vision_stamp_rejected == before + 1
    assert not nav.vision_desync   # one frame is not a desync


def test_vision_out_of_sync_is_told_from_one_bad_frame_and_from_flight6():
    """Flight 53: every frame from t = 1 s stamped 0.5 s early: desync after NavConfig.desync_frames
    frames in a row (and the preflight check says so); a one-frame shift (flight 6) never is."""
    state = hover_state((0.0, 0.0, 0.0))
    for fault, expect in ((VioParams(desync_s_at=1.0), True), (VioParams(timestamp_fault_s=1.0), False)):
        cfg = NavSensorConfig(vio=fault)
        nav = NavigationSource(NavConfig())
        seen, first = [], None
        for k, msgs in enumerate(_stream(5, 500, state, cfg)):
            for m in msgs:
                nav.on_message(m)
            seen.append(nav.vision_desync)
            if nav.vision_desync and first is None:
                first = k * 0.004
        assert any(seen) is expect, fault
        if expect:
            assert 1.0 < first < 1.0 + 0.04 + 6 / 30, first   # latency + desync_frames frames
            assert all(seen[int(first / 0.004):]) and not any(seen[:250])
            assert nav.not_converged() == "visual odometry out of sync with the IMU"


def test_imu_truth_is_the_interval_mean_and_keeps_the_ground_contact_impulse():
    """sitl.sensors.interval_imu_frd: for smooth motion the mean of the interval's ends; when the
    ground levels a tilted body within one step the gyro reports that rotation (angle / dt)."""
    from marscoax_base.airframe import AirframeParams
    from sitl.gusts import SinusoidalGust
    from sitl.sensors import interval_imu_frd, true_imu_frd
    from sitl.simulator import World

    w = World(state=hover_state((0.0, 0.0, 1.0)), params=AirframeParams(), gust=SinusoidalGust())
    u = (3.9, 0.3, -0.2, 0.1)
    for _ in range(20):
        prev, a0 = list(w.state), w.accel_enu_mps2(u)
        w.step(u, 4000, 1000)
        f0, r0 = true_imu_frd(prev, a0, 3.71)
        f1, r1 = true_imu_frd(w.state, w.accel_enu_mps2(u), 3.71)
        f, r = interval_imu_frd(prev, w.state, 0.004, 3.71)
        assert all(abs(m - 0.5 * (x + y)) < 1e-4 for m, x, y in zip(f + r, f0 + r0, f1 + r1, strict=True))
    tilted = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, math.radians(20.0), 0.0, 0.3, 0.0, 0.0, 0.0]
    level = tilted[:6] + [0.0, 0.0, 0.3, 0.0, 0.0, 0.0]
    _f, (p, q, r) = interval_imu_frd(tilted, level, 0.004, 3.71)
    assert abs(p * 0.004 + math.radians(20.0)) < 1e-9 and abs(q) < 1e-9 and abs(r) < 1e-9


def test_laser_below_minimum_pins_the_height_only_on_the_ground():
    """A laser flush with the legs (clearance 0: below its minimum on the ground): a reading below
    the minimum means "on the ground" only when not flying: in a take-off's first centimetres it
    must not pull the height (and vertical velocity) to 0."""
    from autopilot.estimation.ekf import EkfParams
    from sitl.rangefinder import RangefinderParams

    state = hover_state((0.0, 0.0, 0.0))
    stream = _stream(4, 400, state, NavSensorConfig(rangefinder=RangefinderParams(clearance_m=0.0)))
    for in_air in (False, True):
        nav = NavigationSource(NavConfig(ekf=EkfParams(range_clearance_m=0.0)))
        for msgs in stream[:300]:
            for m in msgs:
                nav.on_message(m)
        nav.in_air = in_air
        nav.ekf.pos[2] = 0.05     # 5 cm up (e.g. just lifted off)
        for msgs in stream[300:]:
            for m in msgs:
                nav.on_message(m)
        z = nav.ekf.pos[2]
        assert (abs(z) < 0.01) if not in_air else (z > 0.03), (in_air, z)


def test_output_predictor_hands_a_correction_over_with_its_time_constant():
    """An update's correction reaches the controller's state (estimate()) as 1 - exp(-t / tau),
    PX4's output predictor, not as a step; output_tau_s 0 hands over the filter's state itself."""
    from autopilot.estimation.ekf import EkfParams

    state = hover_state((0.0, 0.0, 0.0))
    stream = _stream(6, 400, state)
    imu = [[m for m in msgs if m.get_type() == "HIL_SENSOR"] for msgs in stream[300:]]
    for tau in (0.25, 0.0):
        nav = NavigationSource(NavConfig(ekf=EkfParams(output_tau_s=tau)))
        for msgs in stream[:300]:
            for m in msgs:
                nav.on_message(m)
        x_filter = nav.ekf.pos[0]
        lag0 = nav.ekf.out_lag[0]
        nav.ekf._inject([0.1] + [0.0] * (len(nav.ekf.P) - 1))   # a 0.1 m correction east, as an update makes
        est = nav.estimate(1.2)
        assert nav.ekf.pos[0] == x_filter + 0.1
        if tau == 0.0:
            assert est.pos_enu_m[0] == nav.ekf.pos[0] and nav.ekf.out_lag == [0.0] * 6
            continue
        assert abs(est.pos_enu_m[0] - (x_filter - lag0)) < 1e-12   # nothing handed over yet
        for msgs in imu[:25]:   # 25 samples, 0.1 s, no update among them
            for m in msgs:
                nav.on_message(m)
        expected = (0.1 + lag0) * math.exp(-0.1 / tau)
        assert abs(nav.ekf.out_lag[0] - expected) < 1e-9, (nav.ekf.out_lag[0], expected)


def test_laser_on_its_legs_pins_the_height_in_the_air_or_not():
    """With the default clearance the laser reads the height from the ground up: 5 cm of height
    error on the ground is corrected whether or not the vehicle is flying (a take-off's hops)."""
    state = hover_state((0.0, 0.0, 0.0))
    stream = _stream(4, 400, state)
    for in_air in (False, True):
        nav = NavigationSource(NavConfig())
        for msgs in stream[:300]:
            for m in msgs:
                nav.on_message(m)
        nav.in_air = in_air
        nav.ekf.pos[2] = 0.05
        for msgs in stream[300:]:
            for m in msgs:
                nav.on_message(m)
        assert abs(nav.ekf.pos[2]) < 0.015, (in_air, nav.ekf.pos[2])


def test_ground_side_reports_the_estimator_as_px4_does():
    """ESTIMATOR_STATUS and the relayed DISTANCE_SENSOR exist only while the estimator runs; the
    SYS_STATUS laser and vision bits are present then, and unhealthy when those sensors fail."""
    from autopilot.services.telemetry import TelemetryEncoder
    from autopilot.services.vehicle_status import NavStatus, SensorHealth, VehicleStatus

    enc = TelemetryEncoder(mavlink2.MAVLink(None, srcSystem=1, srcComponent=1))
    laser, vision = mavlink2.MAV_SYS_STATUS_SENSOR_LASER_POSITION, mavlink2.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    truth_fed = VehicleStatus(sensors=SensorHealth.all_healthy())
    assert enc.encode(mavlink2.MAVLINK_MSG_ID_ESTIMATOR_STATUS, truth_fed) is None
    assert enc.encode(mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR, truth_fed) is None
    assert enc.sys_status(truth_fed).onboard_control_sensors_present & (laser | vision) == 0
    nav = NavStatus(time_usec=5_000_000, flags=1 | 2 | 4 | 8 | 64, pos_horiz_ratio=0.3, hagl_ratio=0.1,
                    pos_horiz_accuracy_m=0.02, pos_vert_accuracy_m=0.01, range_cm=123,
                    imu_ok=True, laser_ok=True, vision_ok=True)
    flying = VehicleStatus(sensors=SensorHealth.all_healthy(), nav=nav)
    es = enc.encode(mavlink2.MAVLINK_MSG_ID_ESTIMATOR_STATUS, flying)
    assert es.flags == 1 | 2 | 4 | 8 | 64 and es.pos_horiz_ratio == 0.3
    assert abs(es.pos_horiz_accuracy - 0.02) < 1e-7
    ds = enc.encode(mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR, flying)
    assert ds.current_distance == 123 and ds.orientation == mavlink2.MAV_SENSOR_ROTATION_PITCH_270
    ok = enc.sys_status(flying)
    assert ok.onboard_control_sensors_health & (laser | vision) == laser | vision
    nav.laser_ok = nav.vision_ok = False   # laser and camera lost
    bad = enc.sys_status(flying)
    assert bad.onboard_control_sensors_present & (laser | vision) == laser | vision
    assert bad.onboard_control_sensors_health & (laser | vision) == 0


def test_estimator_flags_say_dead_reckoning_without_vision():
    state = hover_state((0.0, 0.0, 0.0))
    nav = NavigationSource(NavConfig())
    stream = _stream(5, 400, state)
    for msgs in stream:
        for m in msgs:
            nav.on_message(m)
    assert nav.flags() & (1 | 2 | 8) == 1 | 2 | 8 and not nav.flags() & 128
    for msgs in stream[:150]:   # IMU only for 0.6 s (stamps advanced): vision lost
        for m in msgs:
            if m.get_type() == "HIL_SENSOR":
                m.time_usec += 1_600_000
                nav.on_message(m)
    assert not nav.vision_ok and nav.flags() & 128 and not nav.flags() & 8
