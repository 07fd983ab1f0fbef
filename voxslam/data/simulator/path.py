"""The hand-held camera path: C2 splines through waypoints plus smooth hand jitter.

A path is given by :class:`Waypoint` s (position in m, yaw/pitch in degrees, world frame
z up). Waypoint times follow from the walking speed and turn rate needed for each
segment (:func:`waypoint_times`), scaled to the requested duration; position, yaw and
pitch are then interpolated with clamped cubic splines (the camera starts and ends at
rest). On top comes a smooth "hand-held" jitter (:class:`HandheldJitter`): a few random
low-frequency sinusoids per axis and a vertical walking bob whose amplitude follows the
walking speed — all infinitely differentiable, so the motion has no jerks.

Camera orientation: yaw about world z (0 = looking along +x), pitch > 0 looks up, roll
about the viewing direction; the pose maps the optical frame (x right, y down, z
forward) to the world (``world_T_camera``).

The default route (:data:`DEFAULT_WAYPOINTS`) starts in the office (room A) looking at
the table, looks around (shelf, corner, column, crates, cabinet), walks east through the
doorway into the store (room B), faces the bare south wall (a degenerate stretch), scans
the crates, shelves, barrel, pillar and desk, comes back west through the doorway and
ends within a few centimetres of its start with the same view (a loop-closure revisit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...core import se3
from ...core.trajectory import Trajectory

__all__ = [
    "Waypoint",
    "DEFAULT_WAYPOINTS",
    "HandheldJitter",
    "waypoint_times",
    "camera_rotation",
    "hand_held_path",
    "motion_statistics",
]

#: Rotation taking optical-frame axes (x right, y down, z forward) to body axes
#: (x forward, y left, z up).
BODY_R_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class Waypoint:
    """A pose the camera passes through: position (m) and viewing direction (deg).

    ``yaw_deg`` is *unwrapped* (a route that keeps turning left keeps increasing it), so
    the spline turns the short or the long way exactly as written.
    """

    x: float
    y: float
    z: float
    yaw_deg: float
    pitch_deg: float = 0.0


DEFAULT_WAYPOINTS: tuple[Waypoint, ...] = (
    # room A (office), start looking north-east at the table and whiteboard
    Waypoint(1.20, 0.90, 1.50, 40, -12),
    Waypoint(1.30, 1.20, 1.50, 100, -10),   # north: bin, whiteboard
    Waypoint(1.55, 1.70, 1.48, 170, -15),   # west: the wall shelf
    Waypoint(1.95, 1.85, 1.52, 230, -18),   # south-west corner, radiator
    Waypoint(2.80, 1.75, 1.50, 300, -15),   # south-east: column, crates
    Waypoint(3.40, 2.45, 1.50, 330, -12),
    Waypoint(4.70, 2.90, 1.50, 400, -10),   # north-east: cabinet, printer
    Waypoint(5.45, 2.50, 1.50, 360, -5),    # face the doorway
    Waypoint(6.08, 2.50, 1.50, 360, -5),    # in the doorway
    # room B (store)
    Waypoint(7.00, 2.30, 1.50, 330, -10),
    Waypoint(7.40, 1.75, 1.50, 270, -26),   # the bare south wall: two planes only (wall + floor)
    Waypoint(8.20, 1.65, 1.50, 290, -24),
    Waypoint(8.80, 1.95, 1.50, 330, -22),   # crates in the south-east corner
    Waypoint(9.25, 2.85, 1.50, 360, -12),   # east: shelving unit 1
    Waypoint(9.00, 3.20, 1.55, 420, -12),   # north-east: shelving unit 2, barrel
    Waypoint(8.85, 3.00, 1.55, 480, -10),   # north-west: pillar, pallet, desk
    Waypoint(7.60, 3.00, 1.55, 530, -8),
    Waypoint(6.90, 2.65, 1.50, 540, -5),    # approach the doorway, looking west
    Waypoint(6.08, 2.55, 1.50, 540, -5),
    # back in room A, return to the start view
    Waypoint(5.20, 2.80, 1.50, 520, -10),
    Waypoint(4.20, 2.65, 1.50, 520, -12),
    Waypoint(2.60, 1.95, 1.50, 470, -12),
    Waypoint(1.50, 1.20, 1.50, 420, -12),
    Waypoint(1.22, 0.92, 1.50, 400, -12),
)


@dataclass(frozen=True)
class HandheldJitter:
    """Smooth hand-held perturbation of the spline path.

    Attributes:
        position_rms: RMS offset per axis (m), from ``n_sines`` sinusoids per axis with
            frequencies uniform in ``[freq_lo, freq_hi]`` Hz and random phases.
        angle_rms_deg: RMS of the yaw and pitch perturbation (deg).
        roll_rms_deg: RMS of the roll (deg).
        bob_amplitude: vertical walking bob (m) at ``step_hz`` when walking at
            ``bob_speed`` m/s or faster (proportional to speed below it).
    """

    position_rms: float = 0.008
    angle_rms_deg: float = 0.6
    roll_rms_deg: float = 1.0
    bob_amplitude: float = 0.006
    step_hz: float = 1.8
    bob_speed: float = 0.4
    freq_lo: float = 0.1
    freq_hi: float = 0.9
    n_sines: int = 5

    @classmethod
    def none(cls) -> "HandheldJitter":
        return cls(0.0, 0.0, 0.0, 0.0)


def waypoint_times(waypoints, speed: float = 0.3, turn_rate_deg: float = 25.0,
                   min_segment: float = 1.0) -> np.ndarray:
    """(K,) arrival times (s) at the waypoints, starting at 0.

    Each segment lasts as long as its slowest need: distance / ``speed`` (m/s), yaw or
    pitch change / ``turn_rate_deg`` (deg/s), and at least ``min_segment`` s. The first
    and last segments get 1.5x (the spline accelerates from and decelerates to rest).
    """
    wp = np.array([[w.x, w.y, w.z, w.yaw_deg, w.pitch_deg] for w in waypoints], dtype=np.float64)
    if len(wp) < 2:
        raise ValueError("a path needs at least two waypoints")
    dist = np.linalg.norm(np.diff(wp[:, :3], axis=0), axis=1)
    turn = np.max(np.abs(np.diff(wp[:, 3:5], axis=0)), axis=1)
    seg = np.maximum.reduce([dist / speed, turn / turn_rate_deg, np.full(len(dist), min_segment)])
    seg[0] *= 1.5
    seg[-1] *= 1.5
    return np.concatenate([[0.0], np.cumsum(seg)])


def camera_rotation(yaw_deg, pitch_deg, roll_deg) -> np.ndarray:
    """(N, 3, 3) ``world_R_camera`` (optical frame) from yaw, pitch, roll in degrees."""
    yaw, pitch, roll = (np.radians(np.asarray(a, dtype=np.float64).reshape(-1)) for a in (yaw_deg, pitch_deg, roll_deg))
    z = np.zeros_like(yaw)
    rz = se3.rotvec_to_matrix(np.stack([z, z, yaw], axis=-1))
    ry = se3.rotvec_to_matrix(np.stack([z, -pitch, z], axis=-1))
    rx = se3.rotvec_to_matrix(np.stack([roll, z, z], axis=-1))
    return rz @ ry @ rx @ BODY_R_OPTICAL


def _smooth_noise(t: np.ndarray, rms: float, jitter: HandheldJitter, rng: np.random.Generator) -> np.ndarray:
    """Sum of ``n_sines`` random sinusoids with total RMS ``rms`` at times ``t`` (s)."""
    k = jitter.n_sines
    freq = rng.uniform(jitter.freq_lo, jitter.freq_hi, k)
    phase = rng.uniform(0.0, 2.0 * np.pi, k)
    amp = rms * np.sqrt(2.0 / k)
    return amp * np.sin(2.0 * np.pi * freq[None, :] * t[:, None] + phase[None, :]).sum(axis=1)


def hand_held_path(stamps: np.ndarray, rng: np.random.Generator, *, waypoints=DEFAULT_WAYPOINTS,
                   duration: float = 60.0, jitter: HandheldJitter = HandheldJitter()) -> Trajectory:
    """Camera poses (``world_T_camera``) at ``stamps`` (s, within ``[0, duration]``).

    The waypoint timing of :func:`waypoint_times` is scaled to ``duration`` s. The
    jitter's random frequencies and phases are drawn from ``rng`` (always the same number
    of draws, so the path for a seed does not depend on ``stamps``).
    """
    stamps = np.asarray(stamps, dtype=np.float64).reshape(-1)
    wp = np.array([[w.x, w.y, w.z, w.yaw_deg, w.pitch_deg] for w in waypoints], dtype=np.float64)
    times = waypoint_times(waypoints)
    times *= duration / times[-1]
    from scipy.interpolate import CubicSpline  # here: 0.6 s of import a run on recorded data never needs

    spline = CubicSpline(times, wp, axis=0, bc_type="clamped")
    t = np.clip(stamps, 0.0, duration)
    state = spline(t)
    velocity = spline(t, 1)[:, :3]
    noise = np.stack([_smooth_noise(t, rms, jitter, rng) for rms in
                      (jitter.position_rms,) * 3 + (jitter.angle_rms_deg,) * 2 + (jitter.roll_rms_deg,)], axis=1)
    speed = np.linalg.norm(velocity[:, :2], axis=1)
    bob_phase = rng.uniform(0.0, 2.0 * np.pi)
    bob = jitter.bob_amplitude * np.clip(speed / max(jitter.bob_speed, 1e-9), 0.0, 1.0) \
        * np.sin(2.0 * np.pi * jitter.step_hz * t + bob_phase)
    position = state[:, :3] + noise[:, :3]
    position[:, 2] += bob
    rot = camera_rotation(state[:, 3] + noise[:, 3], state[:, 4] + noise[:, 4], noise[:, 5])
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    poses[:, :3, :3] = rot
    poses[:, :3, 3] = position
    return Trajectory(stamps, poses)


def motion_statistics(trajectory: Trajectory) -> dict:
    """Speed and step sizes of a sampled trajectory.

    Returns a dict with ``length_m``, ``duration_s``, ``max_speed`` (m/s),
    ``max_angular_speed`` (deg/s), ``max_step_m`` and ``max_step_deg`` (per frame),
    ``max_acceleration`` (m/s^2) and ``start_end_distance_m`` /
    ``start_end_angle_deg`` (how close the path returns to its start).
    """
    poses, stamps = trajectory.poses, trajectory.stamps
    dt = np.diff(stamps)
    rel = se3.inverse(poses[:-1]) @ poses[1:]
    step_m = np.linalg.norm(rel[:, :3, 3], axis=1)
    step_deg = np.asarray(se3.rotation_angle_deg(rel[:, :3, :3]))
    vel = np.diff(poses[:, :3, 3], axis=0) / dt[:, None]
    acc = np.diff(vel, axis=0) / (0.5 * (dt[1:] + dt[:-1]))[:, None] if len(vel) > 1 else np.zeros((1, 3))
    end_rel = se3.relative(poses[0], poses[-1])
    return {
        "length_m": float(step_m.sum()),
        "duration_s": float(stamps[-1] - stamps[0]),
        "max_speed": float((step_m / dt).max()),
        "max_angular_speed": float((step_deg / dt).max()),
        "max_step_m": float(step_m.max()),
        "max_step_deg": float(step_deg.max()),
        "max_acceleration": float(np.linalg.norm(acc, axis=1).max()),
        "start_end_distance_m": float(np.linalg.norm(end_rel[:3, 3])),
        "start_end_angle_deg": float(se3.rotation_angle_deg(end_rel[:3, :3])),
    }
