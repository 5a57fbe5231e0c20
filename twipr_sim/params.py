"""Robot, sensor and simulation parameters of the TWIPR (paper Sec. 2.2, 3.1, 4.2).

One frozen dataclass per section of the params file (`robot`, `sensors`, `sim`), with
the paper's values as defaults. Field names are the descriptive YAML/ROS names
(`robot.body_mass`); the paper's symbols (M, m, l, d, r, g, C, K_m, R, L, J, K, I1..I3,
k, T) are read-only properties, so the plant code reads like the paper.

Every field is declared with `twipr_msgs_py.params.schema.param` (unit, description, valid
range), which validation uses and which a node passes on when it declares the parameter.
Bad values raise `ParameterError` (a `ValueError`) with a one-line message naming the
parameter; a params file names only what it changes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar, Self

from twipr_msgs_py.errors import ParameterError
from twipr_msgs_py.params.file import flatten, read_params_file, unflatten
from twipr_msgs_py.params.schema import Section, param
from twipr_msgs_py.topics import PI_PERIOD

__all__ = [
    "LI_ION_OCV",
    "PARAMETER_INFO",
    "DriverDelay",
    "ParameterError",
    "RobotParams",
    "RobotPhysics",
    "SensorParams",
    "SimParams",
    "TwiprParams",
    "derived_current_loop_delays",
    "load_params",
    "params_from_mapping",
]

STANDARD_GRAVITY = 9.80665  # [m/s^2] the "g" of the MPU6050 accelerometer sensitivity
_DEG = math.pi / 180.0  # [rad/deg]
SEED_MAX = 2**63 - 1  # ROS integer parameters are int64
MAX_DELAY_SAMPLES = 8.0  # [samples] largest current-loop delay modelled (< one LQR period)
MOTOR_SCALE_MIN, MOTOR_SCALE_MAX = 0.5, 2.0  # per-motor parameter error factors [1]
LI_ION_OCV: tuple[float, ...] = (
    3.00, 3.45, 3.55, 3.62, 3.68, 3.73, 3.80, 3.87, 3.95, 4.05, 4.20)
"""Open-circuit voltage [V] of one Li-ion (NMC 18650-class) cell at state of charge 0,
0.1, ..., 1 (resting, 25 °C): a typical manufacturer's curve rounded to 10 mV, 3.0 V the
discharge cut-off, 4.2 V full; 3.7 V (the nominal cell) near half charge."""


@dataclass(frozen=True)
class RobotPhysics(Section):
    """The robot's physics as the paper models it (Sec. 4.2, eq. 16): the fields the
    simulated robot (`RobotParams`, the `robot` section) and the controllers' model of it
    (`twipr_sim.model.ModelParams`, the `model` section) share, declared once here.

    YAML name -> paper symbol: body_mass M, wheel_mass m, com_height l (axle to body
    centre of mass), track_width d, wheel_radius r, gravity g, viscous_friction C (per
    wheel axle, on the wheel speed relative to the body), torque_constant K_m (at the
    wheel, after the 1/34 gear; also the back-EMF constant in SI units),
    armature_resistance R, armature_inductance L (eq. 16: 1/R = 0.13919 S,
    L/R = 1.23e-4 s). An optional point payload of payload_mass at payload_height above
    the axle is folded into the effective M, l and body inertias. The paper's symbols
    are read-only properties. A base, not a section of its own (no `SECTION`).
    """

    body_mass: float = param(0.5, "kg", "pendulum body mass M", 1e-3, 1e4)
    wheel_mass: float = param(0.04, "kg", "mass m of one wheel", 1e-4, 1e4)
    com_height: float = param(0.08, "m", "axle to body centre of mass l", 1e-4, 10.0)
    track_width: float = param(0.16, "m", "distance d between the wheels", 1e-4, 10.0)
    wheel_radius: float = param(0.033, "m", "wheel radius r", 1e-4, 10.0)
    gravity: float = param(9.81, "m/s^2", "gravitational acceleration g", 0.0, 100.0)
    viscous_friction: float = param(
        0.005, "N m s/rad", "viscous friction C on each wheel axle", 0.0, 100.0)
    torque_constant: float = param(
        0.41202, "N m/A", "motor torque constant K_m at the wheel", 1e-6, 100.0)
    armature_resistance: float = param(
        1.0 / 0.13919, "ohm", "armature resistance R (eq. 16)", 1e-6, 1e6)
    armature_inductance: float = param(
        1.23e-4 / 0.13919, "H", "armature inductance L (eq. 16)", 1e-9, 10.0)
    supply_voltage: float = param(11.1, "V", "battery voltage, motor voltage limit", 0.1, 1000.0)
    payload_mass: float = param(0.0, "kg", "extra point mass on the body axis", 0.0, 1e4)
    payload_height: float = param(0.0, "m", "height of the payload above the axle", 0.0, 10.0)

    # --- paper symbols (effective values include the payload) -----------------------
    @property
    def M(self) -> float:
        """Effective body mass M [kg] (body + payload)."""
        return self.body_mass + self.payload_mass

    @property
    def m(self) -> float:
        """Wheel mass m [kg]."""
        return self.wheel_mass

    @property
    def l(self) -> float:  # noqa: E743 - the paper's symbol
        """Effective axle-to-centre-of-mass distance l [m] (body + payload)."""
        return (self.body_mass * self.com_height + self.payload_mass * self.payload_height) / (
            self.M)

    @property
    def d(self) -> float:
        """Track width d [m]."""
        return self.track_width

    @property
    def r(self) -> float:
        """Wheel radius r [m]."""
        return self.wheel_radius

    @property
    def g(self) -> float:
        """Gravity g [m/s^2]."""
        return self.gravity

    @property
    def C(self) -> float:
        """Viscous axle friction C [N m s/rad]."""
        return self.viscous_friction

    @property
    def Km(self) -> float:
        """Torque constant K_m at the wheel [N m/A] (= back-EMF constant [V s/rad])."""
        return self.torque_constant

    @property
    def R(self) -> float:
        """Armature resistance R [ohm]."""
        return self.armature_resistance

    @property
    def L(self) -> float:
        """Armature inductance L [H]."""
        return self.armature_inductance

    @property
    def J(self) -> float:
        """Wheel inertia about its axle J = m r^2 / 2 [kg m^2]."""
        return self.m * self.r**2 / 2.0

    @property
    def K(self) -> float:
        """Wheel inertia about a vertical diameter K = m r^2 / 4 [kg m^2]."""
        return self.m * self.r**2 / 4.0

    def _payload_inertia(self) -> float:
        """Parallel-axis inertia [kg m^2] the payload shift adds about the joint CoM."""
        l_eff = self.l
        return (self.body_mass * (self.com_height - l_eff) ** 2
                + self.payload_mass * (self.payload_height - l_eff) ** 2)

    @property
    def I1(self) -> float:
        """Body roll inertia about its CoM, I1 = M_body d^2 / 2 (+ payload) [kg m^2]."""
        return self.body_mass * self.d**2 / 2.0 + self._payload_inertia()

    @property
    def I2(self) -> float:
        """Body pitch inertia about its CoM, I2 = M_body l_body^2 / 2 (+ payload) [kg m^2]."""
        return self.body_mass * self.com_height**2 / 2.0 + self._payload_inertia()

    @property
    def I3(self) -> float:
        """Body yaw inertia about its axis, I3 = M_body d^2 / 2 [kg m^2] (payload on axis)."""
        return self.body_mass * self.d**2 / 2.0

    @property
    def k(self) -> float:
        """Motor current gain k = 1/R [A/V] (eq. 15)."""
        return 1.0 / self.R

    @property
    def T(self) -> float:
        """Electrical time constant T = L/R [s] (eq. 15)."""
        return self.L / self.R


@dataclass(frozen=True)
class RobotParams(RobotPhysics):
    """The simulated robot (the `robot` section): `RobotPhysics` (the paper's physics,
    defaults Sec. 4.2, eq. 16) and what only the simulated truth has.

    floor_slope tilts the floor (rising along the odom +X axis).
    current_loop_delay_samples is the motor driver's sensing + computation delay D
    [samples of the 0.25 ms current-loop period]: the voltage computed from the current
    sample of t_k is applied from t_k + D·Ts (default 0.5, chosen from the paper's Table 2
    test column; docs/current_loop.md). The per-motor *_scale factors give the simulated
    left and right motors their own errors of R and K_m (only the plant uses them: the
    properties R, Km stay nominal); body_contact_pitch is where the body rests on the
    floor (docs/plant.md). The robot as hardware (docs/plant.md): rotor_inertia with
    gear_ratio, gear_efficiency, coulomb_friction (friction_smoothing_speed) and
    stiction_torque (stribeck_speed), gear_backlash, floor_friction (the wheels' slip),
    the battery (battery_cells, battery_state_of_charge, battery_internal_resistance) and
    the PWM driver (pwm_levels, pwm_frequency, driver_dead_time, driver_on_resistance);
    each is off at its default
    and unknown to the controllers' `model` section. current_loop_delay_derived replaces
    the fitted delay by each wheel's own, derived from ina219_conversion_time,
    ina219_read_time, controller_compute_time and pwm_frequency (`DriverDelay`,
    `current_loop_delays`).
    """

    SECTION: ClassVar[str] = "robot"

    floor_slope: float = param(
        0.0, "rad", "floor inclination, rising along odom +X", -math.pi / 4, math.pi / 4)
    current_loop_delay_samples: float = param(
        0.5, "samples of Ts", "current loops' sensing + computation delay: the voltage "
        "computed from the INA219 sample of t_k takes over at t_k + delay*Ts (0 = the ideal "
        "loop; >= 1 lets the graph pipeline; docs/current_loop.md)", 0.0, MAX_DELAY_SAMPLES)
    left_motor_resistance_scale: float = param(
        1.0, "", "simulated truth: left armature resistance = R * this (the controllers keep "
        "designing from the nominal R)", MOTOR_SCALE_MIN, MOTOR_SCALE_MAX)
    right_motor_resistance_scale: float = param(
        1.0, "", "simulated truth: right armature resistance = R * this",
        MOTOR_SCALE_MIN, MOTOR_SCALE_MAX)
    left_torque_constant_scale: float = param(
        1.0, "", "simulated truth: left torque (and back-EMF) constant = K_m * this",
        MOTOR_SCALE_MIN, MOTOR_SCALE_MAX)
    right_torque_constant_scale: float = param(
        1.0, "", "simulated truth: right torque (and back-EMF) constant = K_m * this",
        MOTOR_SCALE_MIN, MOTOR_SCALE_MAX)
    body_contact_pitch: float = param(
        math.pi / 2, "rad", "pitch from the floor normal at which the body rests on the floor "
        "(inelastic contact); pi/2: a body as deep as the wheels, lying flat on its face "
        "(docs/plant.md)", 0.2, 3.0)

    # --- the robot as hardware (docs/plant.md): every effect off by default (the paper's
    # ideal robot); the controllers' `model` section knows none of them -----------------
    rotor_inertia: float = param(
        0.0, "kg m^2", "motor rotor (with encoder disc) inertia about its shaft; each wheel "
        "gets gear_ratio^2 times it, reflected (0 = off)", 0.0, 1e-4)
    gear_ratio: float = param(
        34.0, "", "gear reduction n from motor to wheel (the encoder's 1768 = 13 x 4 x 34 "
        "counts)", 1.0, 1000.0)
    gear_efficiency: float = param(
        1.0, "", "gear efficiency eta: the gear loses (1 - eta)|K_m i| against the wheel's "
        "motion (1 = off)", 0.3, 1.0)
    coulomb_friction: float = param(
        0.0, "N m", "Coulomb friction torque of each gear at the wheel, against the wheel's "
        "motion (0 = off)", 0.0, 1.0)
    friction_smoothing_speed: float = param(
        0.1, "rad/s", "wheel speed over which the gear's Coulomb friction and efficiency loss "
        "change sign (tanh(omega / this))", 1e-3, 10.0)
    stiction_torque: float = param(
        0.0, "N m", "breakaway (static) friction torque of each gear at the wheel, >= "
        "coulomb_friction; it decays to the Coulomb torque above stribeck_speed (0 = off)",
        0.0, 1.0)
    stribeck_speed: float = param(
        0.5, "rad/s", "wheel speed over which the stiction decays to the Coulomb friction "
        "(exp(-(omega / this)^2))", 1e-3, 100.0)
    gear_backlash: float = param(
        0.0, "rad", "backlash of each gear: the angle of play at the wheel through which the "
        "motor side turns freely before it meets the wheel again (0 = off; needs "
        "rotor_inertia > 0)", 0.0, 0.2)
    floor_friction: float = param(
        0.0, "", "friction coefficient mu between each wheel and the floor, static = kinetic: "
        "a wheel slips where it would need more traction than mu times its normal load "
        "(M/2 + m) g cos(floor_slope) (0 = off: rolling without slip; docs/plant.md)",
        0.0, 3.0)
    battery_cells: int = param(
        0, "", "Li-ion cells in series feeding the driver (0 = off: an ideal source of "
        "supply_voltage)", 0, 12)
    battery_state_of_charge: float = param(
        0.5, "", "battery state of charge (0 = the 3.0 V/cell cut-off, 1 = 4.2 V/cell full); "
        "sets the open-circuit voltage", 0.0, 1.0)
    battery_internal_resistance: float = param(
        0.0, "ohm", "battery pack internal resistance (cells, holder, wiring)", 0.0, 10.0)
    pwm_levels: int = param(
        0, "", "duty resolution of the driver's PWM: duty steps of 1/levels (0 = off, a "
        "continuous duty)", 0, 2**20)
    pwm_frequency: float = param(
        20e3, "Hz", "the driver's PWM frequency (sets the dead time's share and the current "
        "ripple)", 100.0, 1e6)
    driver_dead_time: float = param(
        0.0, "s", "H-bridge dead time per switching edge (0 = off)", 0.0, 1e-5)
    driver_on_resistance: float = param(
        0.0, "ohm", "H-bridge on-resistance, upper + lower switch (0 = off)", 0.0, 100.0)
    # --- the current loop's timing, from which the delay is derived per wheel (off by
    # default: current_loop_delay_samples, fitted, is the delay of both wheels) ---------
    current_loop_delay_derived: bool = param(
        False, "", "derive each wheel's current-loop delay from the timing below (INA219 "
        "conversion, I2C reads left then right, compute, PWM update at pwm_frequency) "
        "instead of current_loop_delay_samples (docs/current_loop.md)")
    ina219_conversion_time: float = param(
        84e-6, "s", "INA219 shunt ADC conversion window, both sensors at once (datasheet: "
        "84e-6 at 9 bit, 148e-6 10 bit, 276e-6 11 bit, 532e-6 12 bit); its average lags "
        "by half of it", 0.0, 0.1)
    ina219_read_time: float = param(
        73e-6, "s", "I2C read of one INA219's current register (about 73e-6 at 400 kHz)",
        0.0, 0.01)
    controller_compute_time: float = param(
        5e-6, "s", "one wheel's PI computation and duty write after its read", 0.0, 0.01)

    def __post_init__(self) -> None:
        super().__post_init__()
        if 0.0 < self.stiction_torque < self.coulomb_friction:
            raise ParameterError(
                f"robot.stiction_torque = {self.stiction_torque!r} N m is below "
                f"robot.coulomb_friction = {self.coulomb_friction!r} N m (the breakaway "
                "torque must be at least the sliding one; 0 = no stiction)")
        if self.gear_backlash > 0.0 and self.rotor_inertia <= 0.0:
            raise ParameterError(
                f"robot.gear_backlash = {self.gear_backlash!r} rad needs the motor side's "
                "inertia: robot.rotor_inertia must be > 0 (a massless motor side would cross "
                "the gap in no time)")
        share = 2.0 * self.driver_dead_time * self.pwm_frequency
        if share >= 0.5:
            raise ParameterError(
                f"robot.driver_dead_time = {self.driver_dead_time!r} s is {share:.0%} of the "
                f"PWM period at robot.pwm_frequency = {self.pwm_frequency!r} Hz (must be "
                "< 50 %)")
        _ = self.driver_delay  # checks the driver's timing and derived delays at the door

    @property
    def driver_delay(self) -> DriverDelay:
        """The motor driver's current-loop timing (`DriverDelay`, the owner of the delay)."""
        return DriverDelay(**{f.name: getattr(self, f.name) for f in fields(DriverDelay)})

    @property
    def current_loop_delays(self) -> tuple[float, float]:
        """(D_L, D_R) [samples of Ts]: each wheel's current-loop delay (`DriverDelay.delays`)."""
        return self.driver_delay.delays

    @property
    def battery_open_circuit_voltage(self) -> float:
        """Open-circuit voltage of the pack [V]: battery_cells times the cell's OCV at
        battery_state_of_charge (`LI_ION_OCV`, linear between its points); 0 cells:
        supply_voltage (the ideal source)."""
        if self.battery_cells == 0:
            return self.supply_voltage
        soc = self.battery_state_of_charge * (len(LI_ION_OCV) - 1)
        j = min(int(soc), len(LI_ION_OCV) - 2)
        a = soc - j
        return self.battery_cells * ((1.0 - a) * LI_ION_OCV[j] + a * LI_ION_OCV[j + 1])

    # --- the simulated motors' own errors (the plant only) ------------------------
    @property
    def R_L(self) -> float:
        """Left armature resistance of the simulated motor [ohm] (R · scale)."""
        return self.R * self.left_motor_resistance_scale

    @property
    def R_R(self) -> float:
        """Right armature resistance of the simulated motor [ohm] (R · scale)."""
        return self.R * self.right_motor_resistance_scale

    @property
    def Km_L(self) -> float:
        """Left torque / back-EMF constant of the simulated motor [N m/A] (K_m · scale)."""
        return self.Km * self.left_torque_constant_scale

    @property
    def Km_R(self) -> float:
        """Right torque / back-EMF constant of the simulated motor [N m/A] (K_m · scale)."""
        return self.Km * self.right_torque_constant_scale


@dataclass(frozen=True)
class SensorParams(Section):
    """Sensor models of Sec. 2.2: MPU6050 IMU, 1768-count encoders, INA219 current sensors.

    Noise densities are the MPU6050 datasheet's (gyro 0.005 deg/s/sqrt(Hz), accel
    400 ug/sqrt(Hz)); the white noise per sample has std density * sqrt(imu_rate / 2).
    """

    SECTION: ClassVar[str] = "sensors"

    imu_rate: float = param(400.0, "Hz", "IMU output data rate (noise bandwidth = rate/2)",
                         1.0, 1e4)
    imu_height: float = param(0.10, "m", "IMU position on the body axis above the axle",
                           -1.0, 1.0)
    gyro_filter_delay: float = param(
        0.0, "s", "delay of the MPU6050 gyro's digital low-pass filter (0 = off; DLPF_CFG=1, "
        "188 Hz: 1.9e-3)", 0.0, 0.05)
    accel_filter_delay: float = param(
        0.0, "s", "delay of the MPU6050 accelerometer's digital low-pass filter (0 = off; "
        "DLPF_CFG=1, 184 Hz: 2.0e-3)", 0.0, 0.05)
    gyro_noise_density: float = param(0.005 * _DEG, "rad/s/sqrt(Hz)", "gyro white-noise density",
                                   0.0, 1.0)
    gyro_bias_std: float = param(0.01, "rad/s", "std of the gyro's initial bias per axis",
                              0.0, 1.0)
    gyro_bias_walk: float = param(1e-4, "rad/s/sqrt(s)", "gyro bias random-walk intensity",
                               0.0, 1.0)
    gyro_sensitivity: float = param(131.0, "LSB/(deg/s)", "gyro scale (+-250 deg/s range)",
                                 1.0, 1e5)
    accel_noise_density: float = param(400e-6 * STANDARD_GRAVITY, "m/s^2/sqrt(Hz)",
                                    "accelerometer white-noise density", 0.0, 10.0)
    accel_bias_std: float = param(0.02, "m/s^2", "std of the accelerometer's bias per axis",
                               0.0, 10.0)
    accel_sensitivity: float = param(16384.0, "LSB/g", "accelerometer scale (+-2 g range)",
                                  1.0, 1e6)
    encoder_counts_per_rev: int = param(1768, "counts/rev",
                                     "quadrature counts per wheel revolution (4*13*34)",
                                     1, 10**7)
    current_lsb: float = param(1e-4, "A", "INA219 current LSB (10 uV on a 0.1 ohm shunt)",
                            1e-7, 1.0)
    current_noise_std: float = param(1e-3, "A", "INA219 current noise std per sample", 0.0, 10.0)
    current_range: float = param(3.2, "A", "INA219 full scale (320 mV on 0.1 ohm)", 1e-3, 1000.0)
    noise_enabled: bool = param(True, "", "false: no noise and no biases (quantisation stays)")


@dataclass(frozen=True)
class SimParams(Section):
    """Integrator and initial condition of the simulated plant."""

    SECTION: ClassVar[str] = "sim"

    integrator: str = param("lawson_rk4", "", "fixed-step method per substep",
                            choices=("lawson_rk4", "rk4"))
    substeps: int = param(2, "", "integrator substeps per plant step", 1, 1000)
    initial_pitch: float = param(
        0.0, "rad", "initial lean from upright against gravity (theta(0) minus the floor "
        "slope along the heading; = theta(0) on a flat floor; -robot.floor_slope starts a "
        "robot facing +X perpendicular to its floor)", -math.pi / 2, math.pi / 2)
    initial_yaw: float = param(0.0, "rad", "initial yaw psi(0)", -math.pi, math.pi)

    @property
    def dt(self) -> float:
        """Plant step [s]: the current-loop period Ts (owner: twipr_msgs_py.topics)."""
        return PI_PERIOD

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any] | None) -> Self:
        """As `Section.from_mapping`; a retired sim.dt of an older params file is accepted
        when it equals Ts and a one-line error otherwise."""
        if isinstance(mapping, Mapping) and "dt" in mapping:
            mapping = dict(mapping)
            dt = mapping.pop("dt")
            if dt != PI_PERIOD:
                raise cls.ERROR(f"sim.dt = {dt!r}: the plant step is Ts = {PI_PERIOD} s, "
                                "fixed (remove sim.dt from the params file)")
        return super().from_mapping(mapping)


def _robot_decl(name: str) -> Any:
    """RobotParams' declaration of `name` (default, unit, range), as a field of another
    section."""
    f = RobotParams.__dataclass_fields__[name]
    return field(default=f.default, metadata=f.metadata)


def derived_current_loop_delays(conversion_time: float, read_time: float,
                                compute_time: float, pwm_frequency: float,
                                ts: float = PI_PERIOD) -> tuple[float, float]:
    """(D_L, D_R) [samples of `ts`]: each wheel's current-loop delay from the driver's timing.

    Both INA219s average the current over the same conversion window of
    `conversion_time` [s], which ends at the sample instant t_k: the average lags by half
    the window. Then, in turn, the left sensor is read over I2C (`read_time` [s]), the
    left PI computed and its duty written (`compute_time` [s]), then the same for the
    right. A new duty takes effect at the next PWM period: on average half a period,
    0.5 / `pwm_frequency` [s], later. So

        D_L·Ts = T_conv/2 + T_read + T_compute + T_pwm/2
        D_R·Ts = T_conv/2 + 2 T_read + 2 T_compute + T_pwm/2

    (the right wheel waits for the left's read and computation as well). For the linear
    loop a delay anywhere in it is equivalent, so the sensor's lag is taken as part of
    the delay between the (instantaneous) sample of t_k and the voltage.
    """
    lag = 0.5 * conversion_time + 0.5 / pwm_frequency  # [s]
    per_wheel = read_time + compute_time  # [s]
    return (lag + per_wheel) / ts, (lag + 2.0 * per_wheel) / ts


@dataclass(frozen=True)
class DriverDelay(Section):
    """The `robot` parameters the motor driver's current loop reads itself (with
    RobotParams' own declarations: one owner), so the current-PI node declares these,
    not the whole simulated robot; `delays` is the one place the per-wheel delay is made."""

    SECTION: ClassVar[str] = "robot"

    current_loop_delay_samples: float = _robot_decl("current_loop_delay_samples")
    current_loop_delay_derived: bool = _robot_decl("current_loop_delay_derived")
    ina219_conversion_time: float = _robot_decl("ina219_conversion_time")
    ina219_read_time: float = _robot_decl("ina219_read_time")
    controller_compute_time: float = _robot_decl("controller_compute_time")
    pwm_frequency: float = _robot_decl("pwm_frequency")

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.current_loop_delay_derived:
            return
        fitted = RobotParams.__dataclass_fields__["current_loop_delay_samples"].default
        if self.current_loop_delay_samples != fitted:
            raise ParameterError(
                f"robot.current_loop_delay_samples = {self.current_loop_delay_samples!r} is not "
                "used while robot.current_loop_delay_derived is true (each wheel's delay comes "
                "from the driver's timing; set robot.current_loop_delay_derived=false for a "
                "fitted delay)")
        busy = self.ina219_conversion_time + 2.0 * (self.ina219_read_time
                                                    + self.controller_compute_time)
        if busy > PI_PERIOD:
            raise ParameterError(
                f"robot.ina219_conversion_time = {self.ina219_conversion_time!r} s with two "
                f"reads of robot.ina219_read_time = {self.ina219_read_time!r} s and "
                f"computations of robot.controller_compute_time = "
                f"{self.controller_compute_time!r} s take {busy * 1e6:.0f} us, longer than "
                f"the current loop's period {PI_PERIOD * 1e6:.0f} us (no fresh sample every "
                "period)")
        d_l, d_r = self.delays
        if d_r > MAX_DELAY_SAMPLES:
            raise ParameterError(
                f"robot.current_loop_delay_derived: the right wheel's derived delay {d_r:.3f} "
                f"samples (robot.pwm_frequency = {self.pwm_frequency!r} Hz) is beyond the "
                f"largest modelled, {MAX_DELAY_SAMPLES:g}")
        if math.floor(d_l) != math.floor(d_r):
            raise ParameterError(
                f"robot.current_loop_delay_derived: the derived delays {d_l:.3f} (left) and "
                f"{d_r:.3f} (right) samples lie on both sides of a whole sample, which is not "
                "modelled (both wheels take the voltages of the same step)")

    @property
    def delays(self) -> tuple[float, float]:
        """(D_L, D_R) [samples of Ts]: the derived per-wheel delays
        (`derived_current_loop_delays`) if current_loop_delay_derived, else
        current_loop_delay_samples (fitted) for both wheels."""
        if self.current_loop_delay_derived:
            return derived_current_loop_delays(
                self.ina219_conversion_time, self.ina219_read_time,
                self.controller_compute_time, self.pwm_frequency)
        d = float(self.current_loop_delay_samples)
        return d, d


@dataclass(frozen=True)
class SeedParams(Section):
    """The top-level `seed` of the params file."""

    seed: int = param(0, "", "master seed of every noise source (same seed = same run)",
                      0, SEED_MAX)


_SECTIONS: dict[str, type[Section]] = {
    "robot": RobotParams, "sensors": SensorParams, "sim": SimParams,
}
SECTIONS: tuple[type[Section], ...] = (SeedParams, RobotParams, SensorParams, SimParams)
"""The sections twipr_sim declares (the plant node declares exactly these)."""


@dataclass(frozen=True)
class TwiprParams:
    """Everything twipr_sim needs: robot, sensors, integrator, and the master seed."""

    robot: RobotParams = field(default_factory=RobotParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    sim: SimParams = field(default_factory=SimParams)
    seed: int = 0

    def __post_init__(self) -> None:
        for key, cls in _SECTIONS.items():
            if not isinstance(getattr(self, key), cls):
                raise ParameterError(
                    f"{key} must be a {cls.__name__}, got {type(getattr(self, key)).__name__}")
        object.__setattr__(self, "seed", SeedParams(seed=self.seed).seed)

    def as_flat_dict(self) -> dict[str, Any]:
        """{'seed': 0, 'robot.body_mass': 0.5, ...}: ROS parameter names -> values."""
        nested: dict[str, Any] = {"seed": self.seed}
        for key in _SECTIONS:
            sec = getattr(self, key)
            nested[key] = {f.name: getattr(sec, f.name) for f in fields(sec)}
        return flatten(nested)

    @classmethod
    def from_flat_dict(cls, flat: Mapping[str, Any]) -> TwiprParams:
        """Inverse of `as_flat_dict` (e.g. from a node's declared parameters)."""
        return params_from_mapping(unflatten(flat))


PARAMETER_INFO: dict[str, tuple[str, float | None, float | None]] = {
    spec.name: (spec.summary, spec.min, spec.max) for sec in SECTIONS for spec in sec.specs()}
"""ROS parameter name -> (description with unit, min, max), from the sections' specs."""


def params_from_mapping(data: Mapping[str, Any]) -> TwiprParams:
    """TwiprParams from the nested mapping of a params file (`read_params_file` output).

    Sections other than robot/sensors/sim belong to other packages and are ignored.
    Missing keys take the declared defaults (the paper's robot); unknown keys inside our
    sections are errors (typo protection).
    """
    return TwiprParams(robot=RobotParams.from_mapping(data.get("robot")),
                       sensors=SensorParams.from_mapping(data.get("sensors")),
                       sim=SimParams.from_mapping(data.get("sim")), seed=data.get("seed", 0))


def load_params(path: str | Path | None = None) -> TwiprParams:
    """Read robot/sensors/sim/seed from a ROS params YAML (None = the declared defaults).

    Raises `ParameterError` for bad values and `ParamsFileError` (also a ValueError)
    for an unreadable file.
    """
    return params_from_mapping(read_params_file(path))

