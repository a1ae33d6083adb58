"""The simulated drive against physical relations, python-control and the paper's eqs. 40-41."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import control
import numpy as np
import pytest
from conftest import ramp

import ident
from plant_sim import ConfigError, HydraulicConfig, LinearConfig, Plant, load_config
from plant_sim.config import Cylinder, Effects, Integration, Load, Oil, Sensor

DEFAULT_TOML = Path(__file__).parent.parent / "configs" / "plant" / "flying_saw.toml"
ALL_OFF = Effects(**{f.name: False for f in dataclasses.fields(Effects)})
QUIET = Sensor(delay_s=0.002)  # the default tacho's delay, without noise, ripple or ADC


def default_config(**changes) -> HydraulicConfig:
    return dataclasses.replace(load_config(DEFAULT_TOML), **changes)


def small_signal_plant(**changes) -> Plant:
    return Plant.from_config(default_config(**{"effects": ALL_OFF, "sensor": QUIET, **changes}))


def test_load_mode_is_the_papers_design_pair() -> None:
    """Eq. (41): wn = 12.55 rad/s, zeta = 0.70 from the TOML's physical parameters."""
    wn, zeta = Plant.from_toml(DEFAULT_TOML).load_mode()
    assert wn == pytest.approx(12.55, rel=2e-3)
    assert zeta == pytest.approx(0.70, abs=2e-3)


def test_second_order_identification_lands_on_eq_40() -> None:
    """A 2nd-order moment fit of the small-signal, noise-free ramp response: within 3% of
    wn = 10.847 rad/s and 0.03 of zeta = 0.6928 (the paper's identified drive)."""
    plant = small_signal_plant()
    t = np.arange(0.0, 4.0, 0.005)
    u = ramp(t, 0.35, 0.05)
    y = plant.simulate(t, u)
    result = ident.identify(ident.Record(t, u, y), ident.Settings(order=2, method="moments"))
    assert result.model.wn_rad_s == pytest.approx(10.847, rel=0.03)
    assert result.model.zeta == pytest.approx(0.6928, abs=0.03)
    # The refined 2nd-order fit with dead time separates the valve, pump and sensor lags
    # (about 17 ms) from the load mode: what is left is the design pair of eq. (41).
    refined = ident.identify(ident.Record(t, u, y), ident.Settings(order=2))
    assert refined.model.wn_rad_s == pytest.approx(12.55, rel=0.03)
    assert refined.model.zeta == pytest.approx(0.70, abs=0.03)
    assert 0.010 < refined.delay_s < 0.025
    assert refined.t_eq_s == pytest.approx(result.model.a1_over_a0_s, rel=0.02)


def test_simulation_matches_python_control_on_the_linearisation() -> None:
    """Within 0.1% of the input at the default step, converging as Heun's method should
    (2nd order: a 5x smaller step, about 25x smaller error)."""
    t = np.arange(0.0, 3.0, 0.005)
    u = ramp(t, 0.35, 0.02)
    errors = []
    for step in (2.5e-3, 5e-4):
        plant = small_signal_plant(sensor=Sensor(), integration=Integration(step_s=step))
        y_lin = control.forced_response(plant.linearize(), T=t, U=u).outputs
        errors.append(float(np.max(np.abs(plant.simulate(t, u) - y_lin))))
    assert errors[0] < 1e-3 * 0.02
    assert errors[1] < errors[0] / 10


def test_hydraulic_frequency_from_bulk_modulus_volume_and_mass() -> None:
    """wh = sqrt(4 beta A^2 / (Vt m)) against the ringing of the undamped simulated drive,
    at mid-stroke and, with beta A^2/m (1/V1 + 1/V2), off-centre."""
    for position in (0.0, 1.5):
        cyl = dataclasses.replace(
            load_config(DEFAULT_TOML).cylinder, bleed_m3_s_pa=0.0, initial_position_m=position
        )
        plant = small_signal_plant(cylinder=cyl, load=Load(viscous_n_s_m=0.0))
        t = np.arange(0.0, 3.0, 0.001)
        v = plant.simulate(t, np.full_like(t, 0.01))
        late = t > 0.5  # valve and pump settled: what rings is the load mode
        swing = v[late] - np.mean(v[late])
        ups = np.flatnonzero((swing[:-1] < 0) & (swing[1:] >= 0))
        period_s = np.mean(np.diff(t[late][ups]))
        beta, area, m = 1.0e9, cyl.piston_area_m2, 5000.0
        v1 = cyl.hose_volume_m3 + area * (cyl.stroke_m / 2 + position)
        v2 = cyl.hose_volume_m3 + area * (cyl.stroke_m / 2 - position)
        wh = math.sqrt(beta * area**2 / m * (1 / v1 + 1 / v2))
        if position == 0.0:
            assert wh == pytest.approx(math.sqrt(4 * beta * area**2 / ((v1 + v2) * m)))
        # The piston moves 2 cm in 3 s: the volumes hardly change during the record.
        assert 2 * math.pi / period_s == pytest.approx(wh, rel=5e-3)


def test_static_droop_from_bleed_and_friction() -> None:
    """Steady state: A Q = A^2 v + C (b v + F_c), Q = A u at full-scale scaling."""
    cfg = default_config(sensor=Sensor())
    plant = Plant.from_config(cfg)
    t = np.arange(0.0, 4.0, 0.005)
    u_final = 0.5
    v = plant.simulate(t, ramp(t, 0.35, u_final))
    area = cfg.cylinder.piston_area_m2
    # The two chambers' leakage to the preload acts as a second, tiny bleed in parallel.
    c = cfg.cylinder.bleed_m3_s_pa + cfg.cylinder.external_leakage_m3_s_pa / 2
    b, fc = cfg.load.viscous_n_s_m, cfg.load.coulomb_n
    expected = (area**2 * u_final - c * fc) / (area**2 + b * c)
    assert v[-1] == pytest.approx(expected, rel=1e-4)
    assert plant.linearize().dcgain() == pytest.approx(area**2 / (area**2 + b * c), rel=1e-5)


def test_slew_rate_limit_on_a_step_and_its_effect_on_the_model() -> None:
    cfg = default_config(sensor=Sensor())
    plant = Plant.from_config(cfg)
    t = np.arange(0.0, 3.0, 0.005)
    step = np.where(t > 0.1, 1.2, 0.0)
    swash = []
    plant.reset()
    for k in range(1, t.size):
        plant.advance(step[k - 1], step[k - 1], 0.005)
        swash.append(plant.state[2])
    rate = np.diff(swash) / 0.005
    assert np.max(rate) == pytest.approx(cfg.pump.slew_rate_limit_per_s, rel=1e-6)
    # The paper's reason for ramps: a fast large command runs into the slew limit and
    # identifies a slower drive than the same command with the limit switched off.
    t = np.arange(0.0, 3.0, 0.005)  # 1.2 m/s for 3 s: inside the 4.7 m to the end stop
    fast = ramp(t, 0.05, 1.2, start_s=0.1)
    unlimited = dataclasses.replace(cfg.effects, slew_rate_limit=False)
    models = [
        ident.identify(
            ident.Record(t, fast, p.simulate(t, fast)),
            ident.Settings(order=2, tail_tolerance=1e-2, method="moments"),
        )
        for p in (plant, Plant.from_config(dataclasses.replace(cfg, effects=unlimited)))
    ]
    assert models[0].model.a1_over_a0_s > 1.3 * models[1].model.a1_over_a0_s


def test_saturation_is_reported() -> None:
    plant = Plant.from_config(default_config())
    plant.advance(3.0, 3.0, 0.05)
    assert plant.saturation.spool and plant.saturation.slew
    plant.reset()
    plant.advance(0.01, 0.01, 0.005)
    assert not plant.saturation.any


def test_sensor_scaling_quantisation_and_clipping() -> None:
    """6 V per m/s through a 16-bit ADC of +-20 V, reported back in m/s."""
    plant = Plant.from_config(
        LinearConfig(a=(1.0, 0.01), sensor=Sensor(adc_bits=16, adc_range_v=20.0))
    )
    lsb_v = 40.0 / 65536
    for target in (0.123456, 1.5, -2.0):
        plant.reset()
        plant.advance(target, target, 1.0)  # 100 time constants: settled
        expected = round(6.0 * target / lsb_v) * lsb_v / 6.0
        assert plant.measure() == pytest.approx(expected, abs=1e-12)
    plant.reset()
    plant.advance(5.0, 5.0, 1.0)
    assert plant.measure() == pytest.approx(20.0 / 6.0, abs=lsb_v)


def test_transport_delay_shifts_the_response() -> None:
    a = (1.0, 0.3, 0.02)
    plant = Plant.from_config(LinearConfig(a=a, sensor=Sensor(delay_s=0.02)))
    t = np.arange(0.0, 2.0, 0.005)
    u = ramp(t, 0.2, 1.0)
    y = plant.simulate(t, u)
    shifted = np.interp(
        t - 0.02,
        t,
        control.forced_response(control.tf([1.0], list(a[::-1])), T=t, U=u).outputs,
        left=0.0,
    )
    np.testing.assert_allclose(y, shifted, atol=1e-9)


def test_linear_kind_is_exactly_the_papers_w() -> None:
    a = (1.0, 2.6, 2.2, 0.6)  # (s + 1)^2 (0.6 s + 1)
    plant = Plant.from_config(LinearConfig(a=a))
    t = np.arange(0.0, 30.0, 0.01)
    u = ramp(t, 0.5, 1.0)
    y = plant.simulate(t, u)
    y_ref = control.forced_response(control.tf([1.0], list(a[::-1])), T=t, U=u).outputs
    np.testing.assert_allclose(y, y_ref, atol=1e-10)
    np.testing.assert_allclose(ident.identify(ident.Record(t, u, y)).model.a, a, rtol=1e-6)


def test_noise_is_seeded_per_run() -> None:
    plant = Plant.from_config(default_config())
    t = np.arange(0.0, 0.5, 0.005)
    u = np.zeros_like(t)
    first, again, run1 = plant.simulate(t, u), plant.simulate(t, u), plant.simulate(t, u, run=1)
    np.testing.assert_array_equal(first, again)
    assert np.std(first) > 0 and not np.array_equal(first, run1)


def test_temperature_drift_between_runs() -> None:
    """Hotter oil: lower bulk modulus, thinner oil (more bleed): a softer, better damped
    load mode, by the relations in ``config.Oil``."""
    oil = Oil(drift_c_per_run=10.0)
    plant = Plant.from_config(default_config(oil=oil))
    cold = plant.load_mode()
    plant.reset(run=2)
    assert plant.temperature_c == 60.0
    assert plant.bulk_modulus_pa == pytest.approx(1e9 * (1 - 0.004 * 20))
    assert plant.bleed_m3_s_pa == pytest.approx(5.75e-11 * math.exp(0.03 * 20))
    hot = plant.load_mode()
    assert hot[0] < cold[0] and hot[1] > cold[1]


def test_every_effect_can_be_switched_off() -> None:
    """With all effects and noise off, a large fast command is as linear as a small one."""
    plant = small_signal_plant(sensor=Sensor())
    t = np.arange(0.0, 2.0, 0.005)
    u = ramp(t, 0.05, 1.0)
    np.testing.assert_allclose(plant.simulate(t, 3 * u), 3 * plant.simulate(t, u), atol=1e-9)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[valve]\ndamping = -1\n", "valve.damping: -1 is outside the allowed range [0.05, 5]"),
        ("[valve]\ndampnig = 0.7\n", "valve.dampnig: unknown key; did you mean damping?"),
        ("[pump]\nspeed_rpm = 'fast'\n", "pump.speed_rpm: expected a number, got a string"),
        ("kind = 'electric'\n", "kind: 'electric' is not one of"),
        ("kind = 'linear'\na = [1.0]\n", "a: give at least [a_0, a_1]"),
        ("kind = 'linear'\n", "a: missing"),
        ("[effects]\nfriction = 1\n", "effects.friction: expected true or false"),
        ("[valve\n", "not valid TOML"),
    ],
)
def test_bad_config_names_the_key(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "plant.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"plant\.toml") as info:
        load_config(path)
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_a_plant_file_is_parsed_once_until_it_changes(tmp_path: Path) -> None:
    """The campaign asks for the plant's config three times: one parse, shared (a config is
    frozen); an edited file is read afresh; a file that goes away is one line again."""
    path = tmp_path / "plant.toml"
    path.write_text("kind = 'linear'\na = [1.0, 0.5]\n")
    first = load_config(path)
    assert load_config(path) is first
    path.write_text("kind = 'linear'\na = [1.0, 0.25, 0.01]\n")
    assert load_config(path).a == (1.0, 0.25, 0.01)
    path.unlink()
    with pytest.raises(ConfigError, match=r"plant\.toml: no such file"):
        load_config(path)


def test_volumes_and_position_stay_physical_at_the_end_stop() -> None:
    cfg = default_config(cylinder=Cylinder(initial_position_m=2.4), sensor=Sensor())
    plant = Plant.from_config(cfg)
    for _ in range(400):
        plant.advance(1.0, 1.0, 0.005)
    assert plant.position_m < 2.5 + 0.01
    assert plant.saturation.end_stop and plant.saturation.relief
    assert abs(plant.velocity_m_s) < 0.05


def test_linearisation_about_a_running_velocity() -> None:
    """About 0.5 m/s: the small-signal gain of a further 0.01 m/s step, simulated from the
    steady state, is the linearisation's DC gain."""
    plant = Plant.from_config(default_config(sensor=Sensor()))
    tf = plant.linearize(velocity_m_s=0.5)
    plant.reset()
    for _ in range(400):
        plant.advance(0.5, 0.5, 0.005)
    before = plant.velocity_m_s
    for _ in range(400):
        plant.advance(0.51, 0.51, 0.005)
    assert (plant.velocity_m_s - before) / 0.01 == pytest.approx(tf.dcgain(), rel=1e-3)
