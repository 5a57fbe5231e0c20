"""Estimator node: Kalman tilt filter + wheel odometry (paper Sec. 2.2) → /odom, /imu/data.

Event driven: when the IMU sample (/imu/data_raw) and the encoder angles (/joint_states)
of the same step t_k have both arrived, it runs `twipr_estimation.odometry.StateEstimator`
(built by `make_state_estimator`, as in the ROS-free runner) and publishes the estimate stamped t_k:
/odom (frame odom, child base_link, orientation = estimated yaw and pitch) and /imu/data
(Kalman pitch as orientation, bias-corrected pitch rate). Encoder angles carry exact
integer counts (angle = counts·2π/N_c), recovered here by rounding.

Reset (/twipr/reset_event, docs/safety.md): the plant stood the robot up at rest where
it lies, keeping its position and heading. From the first IMU/encoder pair stamped at or
after the reset the node runs a fresh estimator (the filters start as at start-up: the
Kalman tilt at the accelerometer angle of the robot at rest, speeds 0) on the counts
relative to those of that pair, and places its output in the frame of the last estimate
before the reset: X, Y and yaw go on from where they were. The node acknowledges on
/twipr/reset_ack.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from twipr_estimation.estimator_core import EstimatorCore
from twipr_estimation.odometry import EstimationParams, make_state_estimator
from twipr_msgs_py import convert
from twipr_msgs_py.cdr import CdrTemplate, FieldReader, JointStateReader
from twipr_msgs_py.geometry import yaw_pitch_to_quaternion
from twipr_msgs_py.node import (
    IMU_RAW_FIELDS,
    ODOM_FIELDS,
    GraphNode,
    MissCounter,
    ReadyGate,
    declare_sections,
    run_node,
)
from twipr_msgs_py.node.reset import ResetHook
from twipr_msgs_py.topics import ESTIMATOR, IMU_FILTERED, IMU_RAW, JOINT_STATES, LQR_PERIOD, ODOM
from twipr_sim.model import ModelParams
from twipr_sim.params import SensorParams, params_from_mapping

IMU_FIELDS = (
    "orientation.x", "orientation.y", "orientation.z", "orientation.w",
    "angular_velocity.x", "angular_velocity.y", "angular_velocity.z",
    "linear_acceleration.x", "linear_acceleration.y", "linear_acceleration.z",
)


class EstimatorNode(GraphNode):
    """Turns raw IMU + encoder samples of t_k into the state estimate stamped t_k."""

    def __init__(self, node_name: str = ESTIMATOR, **node_args: Any) -> None:
        super().__init__(node_name, **node_args)  # sim time from /clock
        values = declare_sections(self, [ModelParams, SensorParams, EstimationParams])
        p = params_from_mapping(values)
        self.counts_per_rev = p.sensors.encoder_counts_per_rev
        self._count_scale = self.counts_per_rev / (2.0 * math.pi)  # [counts/rad]
        # the factory twipr_bringup.offline.runner builds its estimator with
        # r, d, g from the controller's model (the `model` section), never the robot's
        model = ModelParams.from_mapping(values["model"])
        make = lambda: make_state_estimator(p, values["estimation"], LQR_PERIOD,  # noqa: E731
                                            model=model)
        self._odom_t = CdrTemplate(convert.odometry(0, 0, 0, 0, 0, 0, 0, 0), ODOM_FIELDS)
        self._imu_t = CdrTemplate(convert.imu(0, (0, 0, 0), (0, 0, 0), pitch=0.0), IMU_FIELDS)
        self._enc = JointStateReader(
            convert.joint_state(0, convert.WHEEL_JOINTS, position=[0.0, 0.0],
                                velocity=[0.0, 0.0]), field="position")
        self.pub_odom = self.create_publisher(ODOM.msg_class, ODOM.name, ODOM.qos())
        self.pub_imu = self.create_publisher(IMU_FILTERED.msg_class, IMU_FILTERED.name,
                                             IMU_FILTERED.qos())
        # the plant's samples as raw bytes, read at fixed offsets (deserialized otherwise)
        self._imu_raw = FieldReader(convert.imu(0, (0, 0, 0), (0, 0, 0)), IMU_RAW_FIELDS)
        self.sub_imu = self.create_subscription(IMU_RAW.msg_class, IMU_RAW.name, self._on_imu,
                                                IMU_RAW.qos(), raw=True)
        self.sub_enc = self.create_subscription(JOINT_STATES.msg_class, JOINT_STATES.name,
                                                self._on_encoders, JOINT_STATES.qos(),
                                                raw=True)
        self._imu: tuple[int, tuple[float, ...], tuple[float, ...]] | None = None
        self._counts: tuple[int, int, int] | None = None
        self._last_stamp = -1
        self._last: tuple[bytes, bytes] = (b"", b"")
        self.dropped = MissCounter(self, "IMU/encoder samples without a partner (dropped)")
        self.reset_hook = ResetHook(self)
        # the estimator and the reset's frame bookkeeping: the runner's own core
        self.core = EstimatorCore(make, self.reset_hook)
        self.ready_gate = ReadyGate(self, [self.pub_odom, (self.reset_hook.pub, 0)],
                                    [self.sub_imu, self.sub_enc])

    def _on_imu(self, data: bytes) -> None:
        stamp, v = self._imu_raw.read(data)
        self.check_stamp(stamp, "IMU sample")
        if self._duplicate(stamp):
            return
        gyro, accel = v[:3], v[3:]
        # the door: a NaN would poison the Kalman filters for good
        if not all(math.isfinite(v) for v in (*gyro, *accel)):
            raise ValueError(f"non-finite IMU sample gyro={gyro} accel={accel}")
        self._imu = (stamp, gyro, accel)
        self._try()

    def _on_encoders(self, data: bytes) -> None:
        stamp, (phi_l, phi_r) = self._enc.read(data)
        if not (math.isfinite(phi_l) and math.isfinite(phi_r)):
            raise ValueError(f"non-finite encoder angles ({phi_l}, {phi_r})")
        self.check_stamp(stamp, "encoder sample")
        if self._duplicate(stamp):
            return
        s = self._count_scale
        self._counts = (stamp, round(phi_l * s), round(phi_r * s))
        self._try()

    def _duplicate(self, stamp: int) -> bool:
        if stamp > self._last_stamp:
            return False
        if stamp == self._last_stamp:  # re-sent by a stalled plant: answer again
            self.pub_odom.publish(self._last[0])
            self.pub_imu.publish(self._last[1])
        return True

    def _try(self) -> None:
        imu, cnt = self._imu, self._counts
        if imu is None or cnt is None:
            return
        if imu[0] != cnt[0]:  # keep the newer one, drop the older (realtime only)
            if imu[0] < cnt[0]:
                self._imu = None
            else:
                self._counts = None
            self.dropped.count += 1
            return
        stamp, gyro, accel = imu
        self._imu = self._counts = None
        X, Y, yaw, e = self.core.update(stamp, gyro, accel, cnt[1], cnt[2])
        if self.core.rearmed_at is not None:
            X0, Y0, yaw0 = self.core.rearmed_at
            self.get_logger().info(f"reset applied: filters re-initialised at X = {X0:.3f} m, "
                                   f"Y = {Y0:.3f} m, yaw = {yaw0:.3f} rad")
        qx, qy, qz, qw = yaw_pitch_to_quaternion(yaw, e.pitch)
        odom = self._odom_t.pack(stamp, X, Y, qx, qy, qz, qw, e.x_dot, e.pitch_rate,
                                 e.yaw_rate)
        px, py, pz, pw = yaw_pitch_to_quaternion(0.0, e.pitch)
        imu_b = self._imu_t.pack(stamp, px, py, pz, pw, gyro[0],
                                 e.pitch_rate, gyro[2], accel[0], accel[1], accel[2])
        self._last_stamp = stamp
        self._last = (odom, imu_b)
        self.pub_odom.publish(odom)
        self.pub_imu.publish(imu_b)

    @property
    def estimator(self) -> Any:
        """The `StateEstimator` running now (a fresh one after each reset)."""
        return self.core.estimator

    def destroy_node(self) -> None:
        if self.dropped.count:
            self.dropped.report(final=True)
        super().destroy_node()


def main(args: Sequence[str] | None = None) -> int:
    """Console script twipr-estimator."""
    return run_node(lambda: EstimatorNode(), args)


if __name__ == "__main__":
    raise SystemExit(main())
