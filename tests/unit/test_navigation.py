"""Navigation sensors (sitl) and the EKF (autopilot.estimation): pure, seeded, fast."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from autopilot.estimation.navigation import NavConfig, NavigationSource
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
    assert rng.current_distance < rng.min_distance   # on the ground: below the laser's minimum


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


def test_estimator_aligns_on_the_ground_and_rejects_stale_vision_stamps():
    state = hover_state((1.0, 2.0, 0.0))
    nav = NavigationSource(NavConfig())
    stream = _stream(3, 500, state)
    for msgs in stream:
        for m in msgs:
            nav.on_message(m)
    est = nav.estimate(2.0)
    assert est is not None
    assert math.hypot(est.pos_enu_m[0] - 1.0, est.pos_enu_m[1] - 2.0) < 0.05
    assert abs(est.pos_enu_m[2]) < 0.05
    assert max(abs(est.euler_rad[0]), abs(est.euler_rad[1])) < math.radians(1.0)
    assert nav.not_converged() is None
    vio = next(m for m in stream[-1] + stream[-2] + stream[-3] + stream[-4] + stream[-5] + stream[-6]
               + stream[-7] + stream[-8] + stream[-9] if m.get_type() == "ODOMETRY")
    vio.time_usec -= 500_000      # flight 53: half a second off the IMU clock
    before = nav.counters.vision_stamp_rejected
    nav.on_message(vio)
    assert nav.counters.vision_stamp_rejected == before + 1
