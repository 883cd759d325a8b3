import numpy as np

from cfkit.geometry.transforms import quat_to_matrix
from cfkit.sim.dynamics import DroneDynamics, DynamicsParams


def run(drone, seconds, dt=0.01):
    history = []
    for _ in range(int(seconds / dt)):
        drone.step(dt)
        history.append((drone.state.position.copy(), drone.state.velocity.copy(), drone.state.acceleration.copy()))
    return history


def test_reaches_position_setpoint_with_lag_and_limits():
    params = DynamicsParams(wobble_position_m=0.0, wobble_attitude_rad=0.0)
    drone = DroneDynamics([0, 0, 1], params=params)
    drone.set_position_setpoint([2.0, 0, 1])
    history = run(drone, 5.0)
    positions = np.array([h[0] for h in history])
    speeds = np.linalg.norm([h[1] for h in history], axis=1)
    accels = np.linalg.norm([h[2] for h in history], axis=1)
    assert positions[10, 0] < 0.05  # 0.1 s later it has barely moved: lag
    assert abs(positions[-1, 0] - 2.0) < 0.01
    assert speeds.max() <= params.max_speed_m_s + 1e-9
    assert accels.max() <= params.max_accel_m_s2 + 1e-9
    assert positions[:, 0].max() < 2.1  # damped, little overshoot


def test_tilts_with_acceleration_and_hovers_level():
    drone = DroneDynamics([0, 0, 1], params=DynamicsParams(wobble_attitude_rad=0.0, wobble_position_m=0.0))
    drone.set_position_setpoint([3.0, 0, 1])
    drone.step(0.2)
    z_body = quat_to_matrix(drone.quaternion) @ [0, 0, 1]
    assert z_body[0] > 0.1  # thrust leans forward: nose down while accelerating along +x
    drone.set_position_setpoint(drone.state.position)
    run(drone, 6.0)
    np.testing.assert_allclose(quat_to_matrix(drone.quaternion) @ [0, 0, 1], [0, 0, 1], atol=1e-3)


def test_velocity_setpoint_and_yaw():
    drone = DroneDynamics([0, 0, 1], params=DynamicsParams(wobble_position_m=0.0))
    drone.set_velocity_setpoint([0, 0.5, 0], yaw=1.0)
    run(drone, 3.0)
    np.testing.assert_allclose(drone.state.velocity, [0, 0.5, 0], atol=1e-3)
    assert abs(drone.state.yaw - 1.0) < 1e-3


def test_hover_wobble_is_small_and_seeded():
    a = DroneDynamics([0, 0, 1], rng=np.random.default_rng(1))
    b = DroneDynamics([0, 0, 1], rng=np.random.default_rng(1))
    pa = [(a.step(0.01), a.position.copy())[1] for _ in range(500)]
    pb = [(b.step(0.01), b.position.copy())[1] for _ in range(500)]
    np.testing.assert_array_equal(pa, pb)
    spread = np.std(np.array(pa) - [0, 0, 1], axis=0)
    assert (spread > 0.002).all() and (spread < 0.03).all()


def test_landed_drone_stays_put():
    drone = DroneDynamics([1, 1, 1])
    drone.land_now()
    drone.set_position_setpoint([3, 3, 3])
    run(drone, 1.0)
    np.testing.assert_allclose(drone.position, [1, 1, 0])
    drone.start()
    drone.set_position_setpoint([1, 1, 0.5])
    run(drone, 4.0)
    assert abs(drone.state.position[2] - 0.5) < 0.02
