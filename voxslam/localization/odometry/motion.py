"""Motion prior for the odometry: where the sensor should be at the next frame.

:class:`ConstantVelocity` keeps the last estimated body-frame motion per second (a twist)
and extrapolates it over the time to the next frame: the prediction is
``pose @ exp(dt * twist)``. With ``enabled=False`` it predicts the last pose (the
identity motion the thesis's frame-to-frame ICP starts from).

Poses are 4x4 ``world_T_sensor``; twists are ``(omega, v)`` in rad/s and m/s, expressed in
the sensor frame of the previous pose.
"""

from __future__ import annotations

import numpy as np

from ...core import se3

__all__ = ["ConstantVelocity", "twist_between", "apply_twist"]


def twist_between(pose_a: np.ndarray, pose_b: np.ndarray, dt: float) -> np.ndarray:
    """Body-frame twist (6,) that moves ``pose_a`` to ``pose_b`` in ``dt`` seconds.

    Rotation as an axis-angle rate (rad/s), translation as the relative translation per
    second (m/s), both in the frame of ``pose_a``.
    """
    rel = se3.relative(pose_a, pose_b)
    return np.concatenate([se3.matrix_to_rotvec(rel[:3, :3]), rel[:3, 3]]) / float(dt)


def apply_twist(pose: np.ndarray, twist: np.ndarray, dt: float) -> np.ndarray:
    """``pose`` moved by ``dt`` seconds of the body-frame ``twist`` (inverse of
    :func:`twist_between`)."""
    step = np.eye(4)
    step[:3, :3] = se3.rotvec_to_matrix(np.asarray(twist[:3]) * dt)
    step[:3, 3] = np.asarray(twist[3:]) * dt
    return np.asarray(pose, dtype=np.float64) @ step


class ConstantVelocity:
    """Constant-velocity prediction from the last two accepted poses.

    Args:
        enabled: ``False`` predicts no motion (the last pose).
        nominal_dt: frame period (s) used when a stamp is missing or not increasing.
        max_gap: a time gap larger than this many nominal periods resets the velocity
            (the sensor may have stopped or been carried elsewhere).
        max_acceleration, max_angular_acceleration: the velocity changes by at most this
            many m/s^2 and rad/s^2 per update (0 = unbounded): a hand-held or wheeled
            camera cannot change its speed by metres per second between two frames, so one
            bad registration does not become the velocity every later frame starts from.
    """

    def __init__(self, enabled: bool = True, nominal_dt: float = 1.0 / 30.0, max_gap: float = 10.0,
                 max_acceleration: float = 0.0, max_angular_acceleration: float = 0.0) -> None:
        self.enabled = bool(enabled)
        self.nominal_dt = float(nominal_dt)
        self.max_gap = float(max_gap)
        self.max_acceleration = float(max_acceleration)
        self.max_angular_acceleration = float(max_angular_acceleration)
        self.reset()

    def _bounded(self, twist: np.ndarray, dt: float) -> np.ndarray:
        """``twist`` with its change from the current velocity clipped to the acceleration
        bounds (a continuous function of ``twist``)."""
        out = np.array(twist, dtype=np.float64)
        for sl, bound in ((slice(0, 3), self.max_angular_acceleration), (slice(3, 6), self.max_acceleration)):
            if bound > 0:
                change = out[sl] - self.twist[sl]
                norm = float(np.linalg.norm(change))
                if norm > bound * dt:
                    out[sl] = self.twist[sl] + change * (bound * dt / norm)
        return out

    def reset(self) -> None:
        """Forget the pose and velocity."""
        self.pose: np.ndarray | None = None
        self.stamp: float | None = None
        self.twist = np.zeros(6)
        self.velocity_known = False  # False after a reset or a gap: the next velocity is not bounded

    def _dt(self, stamp: float) -> float:
        if self.stamp is None or not np.isfinite(stamp) or stamp <= self.stamp:
            return self.nominal_dt
        return float(stamp - self.stamp)

    def predict(self, stamp: float) -> np.ndarray:
        """Predicted pose at ``stamp`` (s); identity before the first update."""
        if self.pose is None:
            return np.eye(4)
        if not self.enabled:
            return self.pose.copy()
        dt = self._dt(stamp)
        if dt > self.max_gap * self.nominal_dt:
            return self.pose.copy()
        return apply_twist(self.pose, self.twist, dt)

    def update(self, pose: np.ndarray, stamp: float, *, measured: bool = True,
               unobserved: np.ndarray | None = None) -> None:
        """Record the pose estimated at ``stamp``.

        ``measured=False`` (the pose is itself the prediction, e.g. a rejected
        registration) keeps the velocity unchanged. ``unobserved`` (3, K) are world-frame
        translation directions the measurement did not constrain (degenerate geometry):
        along them the velocity keeps its previous value, so a position correction made
        there (e.g. by colour) moves the pose once instead of becoming a velocity that
        every later frame extrapolates.
        """
        pose = np.asarray(pose, dtype=np.float64)
        if self.pose is not None and measured:
            dt = self._dt(stamp)
            if dt > self.max_gap * self.nominal_dt:  # stopped or carried elsewhere: velocity unknown
                self.twist, self.velocity_known = np.zeros(6), False
            else:  # the first velocity after a reset or a gap is taken as measured (need not start at rest)
                twist = twist_between(self.pose, pose, dt)
                if self.velocity_known and unobserved is not None and np.size(unobserved):
                    axes = self.pose[:3, :3].T @ np.asarray(unobserved, dtype=np.float64).reshape(3, -1)  # body frame
                    twist[3:] -= axes @ (axes.T @ (twist[3:] - self.twist[3:]))
                self.twist = self._bounded(twist, dt) if self.velocity_known else twist
                self.velocity_known = True
        self.pose = pose.copy()
        if np.isfinite(stamp) and (self.stamp is None or stamp > self.stamp):
            self.stamp = float(stamp)
        elif self.stamp is not None:
            self.stamp += self.nominal_dt
