"""Sensor models of the robot (paper Sec. 2.2): MPU6050 IMU, encoders, INA219.

- MPU6050 gyro: body angular velocity (−ψ̇ sinθ, θ̇, ψ̇ cosθ) [rad/s] + initial bias +
  random-walk bias + white noise, quantised to 1/131 deg/s (±250 deg/s, int16).
- MPU6050 accelerometer: specific force at the IMU point in the body frame (gravity,
  translation, tangential and centripetal terms, `TwiprPlant.accel_body`) + bias +
  white noise, quantised to 1/16384 g (±2 g, int16). Tilt: θ ≈ atan2(−a_x, a_z).
- Quadrature encoders: integer counts floor(φ·1768/2π) of the wheel angle relative to
  the body (the encoder sits on the motor shaft).
- INA219: armature current + white noise, clipped to the range, quantised to the LSB
  (its arithmetic is twipr_sim.kernel's, shared with the compiled current loop).

Each noise source has its own numpy Generator, all derived from one seed through
`SeedSequence(seed).spawn`, so a run is bit-for-bit reproducible and adding a sample
of one sensor does not shift another's noise. Normals are drawn in blocks, so the
per-call cost is an index and a few float operations.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from twipr_sim import kernel
from twipr_sim.kernel import _imu_reading, _ina
from twipr_sim.params import STANDARD_GRAVITY, SensorParams, TwiprParams

__all__ = [
    "Ina219",
    "Mpu6050",
    "QuadratureEncoder",
    "SensorSuite",
]

_BLOCK = 4096  # normals drawn per refill
_RAD_PER_DEG = math.pi / 180.0


class _PlantLike(Protocol):
    @property
    def t(self) -> float: ...
    def angular_velocity_body(self) -> tuple[float, float, float]: ...
    def accel_body(self, height: float = 0.0) -> tuple[float, float, float]: ...
    def wheel_angles(self) -> tuple[float, float]: ...
    def imu_sample(self, height: float, bias: Sequence[float], imu: np.ndarray,
                   noise: Sequence[float]) -> tuple[float, ...]: ...
    def true_currents(self) -> tuple[float, float]: ...


class _Normals:
    """Standard normals from one Generator, pre-drawn in blocks of `_BLOCK`.

    `next` reads a list (a Python float per call, fast in CPython). `take` hands out
    arrays and keeps the block it ends in as that array (`_rest`, read from `_i`; `_buf`
    is then empty), turned into the list only when `next` reaches it: a compiled run
    takes whole streams and never calls `next` after them."""

    __slots__ = ("_buf", "_i", "_rest", "_rng")

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._buf: list[float] = []
        self._i = 0
        self._rest: np.ndarray | None = None

    def next(self) -> float:
        i = self._i
        if i >= len(self._buf):
            rest = self._rest
            self._rest = None
            if rest is not None and i < rest.size:  # the block `take` ended in
                self._buf = rest.tolist()
            else:
                self._buf = self._rng.standard_normal(_BLOCK).tolist()
                i = 0
        self._i = i + 1
        return self._buf[i]

    def take(self, n: int) -> np.ndarray:
        """The next n normals at once (n,), the values n calls of `next` would return:
        first what the buffer holds, then blocks of `_BLOCK` from the same Generator. The
        stream is left where those calls would leave it, so `next` goes on in step."""
        rest = self._rest
        parts = [np.asarray(self._buf[self._i:], dtype=float) if rest is None
                 else rest[self._i:]]
        have = parts[0].size
        i = self._i + min(n, have)
        while have < n:
            parts.append(self._rng.standard_normal(_BLOCK))
            i = min(_BLOCK, n - have)
            have += _BLOCK
        self._i = i
        if len(parts) > 1:
            self._buf, self._rest = [], parts[-1]
            return np.concatenate(parts)[:n]
        return parts[0][:n] if rest is None else parts[0][:n].copy()

    def mark(self) -> tuple[Any, ...]:
        """Where the stream is (for `restore`)."""
        return self._buf, self._i, self._rest, self._rng.bit_generator.state

    def restore(self, mark: tuple[Any, ...]) -> None:
        """Put the stream back where `mark` was taken."""
        self._buf, self._i, self._rest, self._rng.bit_generator.state = mark


class Mpu6050:
    """MPU6050 gyro + accelerometer; `sample(plant)` at the IMU rate.

    `rng` is spawned into four independent streams: gyro noise, gyro bias walk, accel
    noise and the initial biases. The bias walk uses the simulated time between samples.
    """

    def __init__(self, params: SensorParams, rng: np.random.Generator) -> None:
        self.params = params
        g_noise, g_walk, a_noise, init = rng.spawn(4)
        on = params.noise_enabled
        bw = params.imu_rate / 2.0  # [Hz] noise bandwidth
        self.gyro_std = params.gyro_noise_density * math.sqrt(bw) if on else 0.0  # [rad/s]
        self.accel_std = params.accel_noise_density * math.sqrt(bw) if on else 0.0  # [m/s^2]
        self._walk = params.gyro_bias_walk if on else 0.0  # [rad/s/sqrt(s)]
        self._gn = _Normals(g_noise)
        self._gw = _Normals(g_walk)
        self._an = _Normals(a_noise)
        b = init.standard_normal(6)
        gb = params.gyro_bias_std if on else 0.0
        ab = params.accel_bias_std if on else 0.0
        self._gyro_bias = [gb * float(b[0]), gb * float(b[1]), gb * float(b[2])]  # [rad/s]
        self.accel_bias = (ab * float(b[3]), ab * float(b[4]), ab * float(b[5]))  # [m/s^2]
        self.gyro_lsb = _RAD_PER_DEG / params.gyro_sensitivity  # [rad/s per LSB]
        self.accel_lsb = STANDARD_GRAVITY / params.accel_sensitivity  # [m/s^2 per LSB]
        # twipr_sim.kernel's IMU vector: accel biases, the noise std, the LSBs
        self._imu = np.array([*self.accel_bias, self.gyro_std, self.accel_std,
                              self.gyro_lsb, self.accel_lsb], dtype=float)
        assert self._imu.size == kernel.IMU_SIZE
        self._t_last: float | None = None
        # the digital low-pass filters' delays [s]: each sample reads the true signal of
        # t − delay, linear between the true values of the samples kept here (t, w, f)
        self._delay_g = float(params.gyro_filter_delay)
        self._delay_a = float(params.accel_filter_delay)
        self._history: list[tuple[float, tuple[float, ...], tuple[float, ...]]] = []

    @property
    def gyro_bias(self) -> tuple[float, float, float]:
        """Current true gyro bias [rad/s] (x, y, z)."""
        b = self._gyro_bias
        return (b[0], b[1], b[2])

    def sample(self, plant: _PlantLike) -> tuple[np.ndarray, np.ndarray]:
        """(gyro (3,) [rad/s], accel (3,) [m/s^2]) in the body frame, quantised."""
        t = plant.t
        b = self._gyro_bias
        if self._t_last is not None and t > self._t_last and self._walk > 0.0:
            sw = self._walk * math.sqrt(t - self._t_last)
            gw = self._gw
            b[0] += sw * gw.next()
            b[1] += sw * gw.next()
            b[2] += sw * gw.next()
        self._t_last = t
        gn, an = self._gn, self._an
        noise = (gn.next(), gn.next(), gn.next(), an.next(), an.next(), an.next())
        if self._delay_g > 0.0 or self._delay_a > 0.0:
            w, f = self._delayed(t, plant.angular_velocity_body(),
                                 plant.accel_body(self.params.imu_height))
            r = _imu_reading(*w, *f, *b, self._imu.tolist(), *noise)
        else:  # the kernel's imu_sample: the same `_imu_reading` on the true values
            r = plant.imu_sample(self.params.imu_height, b, self._imu, noise)
        return np.array(r[:3]), np.array(r[3:])

    def _delayed(self, t: float, w: tuple[float, ...], f: tuple[float, ...]
                 ) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """The true rates w [rad/s] and specific force f [m/s^2] of time t − delay (the
        DLPF's group delay), linear between the kept samples; before the first sample,
        the first one's values (the filter starts settled)."""
        hist = self._history
        hist.append((t, tuple(w), tuple(f)))
        keep = t - max(self._delay_g, self._delay_a)
        while len(hist) > 2 and hist[1][0] <= keep:
            hist.pop(0)
        return (self._at(t - self._delay_g, 1) if self._delay_g > 0.0 else tuple(w),
                self._at(t - self._delay_a, 2) if self._delay_a > 0.0 else tuple(f))

    def _at(self, t: float, col: int) -> tuple[float, ...]:
        """Column `col` of the history (1 rates, 2 specific force) at time t [s]."""
        hist = self._history
        values = [h[1] if col == 1 else h[2] for h in hist]
        if t <= hist[0][0]:
            return values[0]
        for k in range(1, len(hist)):
            t0, t1 = hist[k - 1][0], hist[k][0]
            if t <= t1:
                a = (t - t0) / (t1 - t0)
                return tuple((1.0 - a) * p + a * q
                             for p, q in zip(values[k - 1], values[k], strict=True))
        return values[-1]


class QuadratureEncoder:
    """Quadrature encoder: integer counts of an angle, `counts_per_rev` per revolution."""

    def __init__(self, counts_per_rev: int = 1768) -> None:
        if counts_per_rev < 1:
            raise ValueError(f"counts_per_rev must be >= 1, got {counts_per_rev}")
        self.counts_per_rev = int(counts_per_rev)
        self._scale = counts_per_rev / (2.0 * math.pi)  # [counts/rad]

    def counts(self, angle: float) -> int:
        """floor(angle·counts_per_rev/2π) for `angle` [rad]."""
        return math.floor(angle * self._scale)

    def angle(self, counts: int) -> float:
        """Angle [rad] of a count (its lower edge)."""
        return counts / self._scale


class Ina219:
    """INA219 current sensor: noise, clip to ±range, quantise to the LSB [A]."""

    def __init__(self, params: SensorParams, rng: np.random.Generator) -> None:
        self.lsb = params.current_lsb  # [A]
        self.range = params.current_range  # [A]
        self.std = params.current_noise_std if params.noise_enabled else 0.0  # [A]
        self._normals = _Normals(rng)

    def sample(self, i: float) -> float:
        """Measured current [A] for the true current `i` [A] (twipr_sim.kernel's `_ina`,
        the text the compiled current loop runs too). Raises ValueError on a NaN."""
        return _ina(i, self.std, self._normals.next(), self.range, self.lsb)

    def noise(self, n: int) -> np.ndarray:
        """The standard normals (n,) of its next n samples, drawn now (for a compiled loop
        that samples with twipr_sim.kernel's `_ina`); `sample` then goes on after them."""
        return self._normals.take(n)


class SensorSuite:
    """All sensors of the robot, one Generator per noise source from one seed.

    Streams: SeedSequence(seed).spawn(3) -> [IMU (spawned again into 4), INA219 left,
    INA219 right]. `SensorSuite(TwiprParams)` takes sensors and seed from it.
    """

    def __init__(self, params: SensorParams | TwiprParams, seed: int | None = None) -> None:
        if isinstance(params, TwiprParams):
            seed = params.seed if seed is None else seed
            params = params.sensors
        if not isinstance(params, SensorParams):
            raise TypeError(f"expected SensorParams or TwiprParams, got {type(params).__name__}")
        seed = 0 if seed is None else int(seed)
        if seed < 0:
            raise ValueError(f"seed must be >= 0, got {seed}")
        self.params = params
        self.seed = seed
        imu_ss, left_ss, right_ss = np.random.SeedSequence(seed).spawn(3)
        self.mpu = Mpu6050(params, np.random.Generator(np.random.PCG64(imu_ss)))
        self.ina_left = Ina219(params, np.random.Generator(np.random.PCG64(left_ss)))
        self.ina_right = Ina219(params, np.random.Generator(np.random.PCG64(right_ss)))
        self.encoder = QuadratureEncoder(params.encoder_counts_per_rev)

    def imu(self, plant: _PlantLike) -> tuple[np.ndarray, np.ndarray]:
        """MPU6050 sample: (gyro (3,) [rad/s], accel (3,) [m/s^2]), body frame."""
        return self.mpu.sample(plant)

    def encoders(self, plant: _PlantLike) -> tuple[int, int]:
        """(count_L, count_R): integer encoder counts of the wheel angles rel. to the body."""
        phi_L, phi_R = plant.wheel_angles()
        enc = self.encoder
        return enc.counts(phi_L), enc.counts(phi_R)

    def currents(self, plant: _PlantLike) -> tuple[float, float]:
        """(i_L, i_R) [A] as the two INA219 measure them (called every 0.25 ms)."""
        i_L, i_R = plant.true_currents()
        return self.ina_left.sample(i_L), self.ina_right.sample(i_R)
