"""IMU model: gravity on the right axis at rest, configured bias, noise density, bias random
walk, determinism, and exact pass-through when switched off."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from cosim.sim.sensors.imu import G, ImuConfig, ImuModel, read_ideal_imu

XML = """
<mujoco>
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="base_link" pos="0 0 0.3">
      <geom type="box" size="0.1 0.1 0.1"/>
      <site name="imu" pos="0.05 0.02 0.1" euler="{euler}"/>
    </body>
  </worldbody>
  <sensor>
    <gyro name="imu_gyro" site="imu"/>
    <accelerometer name="imu_accel" site="imu"/>
  </sensor>
</mujoco>"""


def ideal(euler: str = "0 0 0") -> tuple[np.ndarray, np.ndarray]:
    model = mujoco.MjModel.from_xml_string(XML.format(euler=euler))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return read_ideal_imu(model, data)


def test_at_rest_reads_gravity_on_the_right_axis_and_the_configured_bias():
    g, a = ideal()
    assert np.allclose(g, 0) and np.allclose(a, [0, 0, 9.81])
    g, a = ideal("90 0 0")  # site rolled 90 deg about x: its y axis points up
    assert np.allclose(a, [0, 9.81, 0], atol=1e-9)
    bias_g, bias_a = (0.01, -0.02, 0.005), (0.1, 0.0, -0.2)
    imu = ImuModel(
        ImuConfig(gyro_bias=bias_g, accel_bias=bias_a, gyro_random_walk=0, accel_random_walk=0),
        np.random.default_rng(1),
    )
    n = 4000
    samples = [imu.sample(np.zeros(3), np.array([0, 0, 9.81]), 0.005) for _ in range(n)]
    gs = np.array([s[0] for s in samples])
    accs = np.array([s[1] for s in samples])
    cfg = imu.config
    tol_g = 5 * cfg.gyro_noise_density / math.sqrt(0.005) / math.sqrt(n)
    tol_a = 5 * cfg.accel_noise_density / math.sqrt(0.005) / math.sqrt(n)
    assert np.allclose(gs.mean(0), bias_g, atol=tol_g)
    assert np.allclose(accs.mean(0), np.add([0, 0, 9.81], bias_a), atol=tol_a)
    # white noise sigma = density / sqrt(dt) (ICM-40609-D: 4.5 mdps/sqrt(Hz), 100 ug/sqrt(Hz))
    assert gs.std(0) == pytest.approx(np.full(3, math.radians(4.5e-3) / math.sqrt(0.005)), rel=0.1)
    assert accs.std(0) == pytest.approx(np.full(3, 100e-6 * G / math.sqrt(0.005)), rel=0.1)


def test_bias_random_walk_grows_as_sqrt_time():
    cfg = ImuConfig(gyro_random_walk=1e-3, accel_random_walk=1e-2)
    dt, steps, runs = 0.005, 400, 150
    finals = []
    for seed in range(runs):
        imu = ImuModel(cfg, np.random.default_rng(seed))
        for _ in range(steps):
            imu.sample(np.zeros(3), np.zeros(3), dt)
        finals.append(np.r_[imu.gyro_bias, imu.accel_bias])
    finals = np.array(finals)
    T = dt * steps
    assert finals[:, :3].std() == pytest.approx(1e-3 * math.sqrt(T), rel=0.15)
    assert finals[:, 3:].std() == pytest.approx(1e-2 * math.sqrt(T), rel=0.15)


def test_deterministic_for_a_seed_and_exact_when_off():
    g, a = ideal()
    runs = []
    for seed in (3, 3, 4):
        imu = ImuModel(ImuConfig(), seed)
        runs.append(np.array([np.r_[imu.sample(g, a)] for _ in range(50)]))
    assert np.array_equal(runs[0], runs[1]) and not np.array_equal(runs[0], runs[2])
    off = ImuModel(ImuConfig(enabled=False, gyro_bias=(1, 1, 1)), 3)
    og, oa = off.sample(g, a)
    assert np.array_equal(og, g) and np.array_equal(oa, a)
    imu = ImuModel(ImuConfig(), 3)
    imu.noise_scale = 0.0
    zg, za = imu.sample(g, a)
    assert np.array_equal(zg, g) and np.array_equal(za, a)


def test_livox_g_units_option_and_bad_input():
    _, a = ideal()
    _, ag = ImuModel(ImuConfig(enabled=False, accel_in_g=True)).sample(np.zeros(3), a)
    assert ag[2] == pytest.approx(9.81 / G)
    with pytest.raises(ValueError, match="3-vectors"):
        ImuModel().sample(np.zeros(2), a)
    with pytest.raises(ValueError, match=r"imu: unknown key"):
        ImuConfig.from_dict({"gyro_noise": 1})
    with pytest.raises(ValueError, match="gyro_bias"):
        ImuConfig(gyro_bias=(1, 2))
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
    with pytest.raises(ValueError, match="no sensor named 'imu_gyro'"):
        read_ideal_imu(model, mujoco.MjData(model))
