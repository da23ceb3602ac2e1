"""simulate.driver_reference iterates Python floats (.tolist()) instead of numpy scalars: the
output array is bit for bit the one of the numpy-scalar loop it replaces, on several maneuvers
and vehicles (real runs' truth) and on hand-made edge cases."""
from __future__ import annotations

import numpy as np
import pytest

from rcp_gateway.algorithms.reference import ReferenceConfig, ReferenceModel
from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
from rcp_gateway.lockstep.simulate import driver_reference, simulate
from sim_plant.params import load_vehicle


def numpy_scalar_loop(truth: dict, vehicle: ControllerVehicleParams) -> np.ndarray:
    """driver_reference as it was (numpy scalars into ReferenceModel.update)."""
    model = ReferenceModel(vehicle, ReferenceConfig())
    t = truth["t"]
    out = np.empty_like(t)
    t_prev = 0.0
    v0 = float(truth["speed"][0])
    for i, (ti, swa) in enumerate(zip(t, truth["steering_wheel_angle"])):
        vx = v0
        out[i] = model.update(swa / vehicle.steering_ratio, vx, ti - t_prev if i else t[1] - t[0]).yaw_rate_ref
        t_prev = ti
    return out


@pytest.mark.parametrize("maneuver, algorithm, vehicle, params", [
    ("sine-with-dwell", "yaw-rate", "suv-thesis", {"amplitude_deg": 270.0}),
    ("sine-with-dwell", "none", "suv-thesis-rigid", {"amplitude_deg": 150.0}),
    ("step-steer", "lateral-force", "suv-thesis", {}),
    ("double-lane-change", "combined", "suv-thesis", {}),
    ("straight", "none", "suv-thesis", {}),
])
def test_driver_reference_is_bit_identical_to_the_numpy_scalar_loop(maneuver, algorithm, vehicle, params):
    r = simulate(maneuver, algorithm, vehicle=vehicle, maneuver_params=params)
    cv = ControllerVehicleParams.from_toml(load_vehicle(vehicle).source)
    new, old = driver_reference(r.truth, cv), numpy_scalar_loop(r.truth, cv)
    assert new.dtype == old.dtype and new.shape == old.shape
    assert new.tobytes() == old.tobytes()
    assert np.any(new != 0.0) == (maneuver != "straight")      # a real reference where it steers


def test_edge_cases_bit_identical_and_same_errors():
    cv = ControllerVehicleParams.from_toml(load_vehicle().source)
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(0.0005, 0.002, 400))
    cases = [
        {"t": t, "speed": np.full(400, 22.2), "steering_wheel_angle": rng.normal(0.0, 2.0, 400)},
        {"t": t, "speed": np.full(400, 0.5), "steering_wheel_angle": rng.normal(0.0, 1.0, 400)},   # creep
        {"t": np.array([0.0, 0.0, 0.001, 0.001, 0.003]), "speed": np.full(5, 30.0),                 # dt 0
         "steering_wheel_angle": np.array([0.1, np.nan, 0.2, -0.3, np.inf])},
    ]
    for truth in cases:
        assert driver_reference(truth, cv).tobytes() == numpy_scalar_loop(truth, cv).tobytes()
    one = {"t": np.array([0.0]), "speed": np.array([20.0]), "steering_wheel_angle": np.array([0.1])}
    empty = {"t": np.array([]), "speed": np.array([]), "steering_wheel_angle": np.array([])}
    for truth in (one, empty):
        with pytest.raises(IndexError):
            numpy_scalar_loop(truth, cv)
        with pytest.raises(IndexError):
            driver_reference(truth, cv)
    f32 = {k: v.astype(np.float32) for k, v in cases[0].items()}    # not float64: the numpy loop itself
    assert driver_reference(f32, cv).tobytes() == numpy_scalar_loop(f32, cv).tobytes()
