"""Solutions of the exercises in notebooks 01..08 — try each exercise before reading its solution.

Every exercise's check cell imports its solution from here behind a comment
``# <- replace with your own answer``, so the notebooks run end to end (CI, the rendered book).
To do an exercise, delete that import and write your own function or prediction under the same
name, then run the check cell: its asserts pass when the answer is right.

Plain functions of numpy arrays (plus scipy where a chapter uses it); ``exNN_k`` is exercise k of
chapter NN. Predictions (``exNN_k_prediction``) are the values the check cell compares with
what the run measures.
"""

from __future__ import annotations

import math

import numpy as np

# ------------------------------------------------------------------------------------ 01 data


def ex01_1(pose_a: np.ndarray, pose_b: np.ndarray) -> tuple[float, float]:
    """Size of the motion from pose ``a`` to pose ``b`` (both 4x4 ``world_T_sensor``):
    ``(translation in m, rotation angle in deg)`` of ``inv(a) @ b``."""
    rel = np.linalg.inv(pose_a) @ pose_b
    distance = float(np.linalg.norm(rel[:3, 3]))
    cos = (np.trace(rel[:3, :3]) - 1.0) / 2.0
    return distance, float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def ex01_2(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Sensor-frame points (N, 3) moved into the world by ``world_T_sensor``: ``R p + t``."""
    return points @ pose[:3, :3].T + pose[:3, 3]


#: Every third frame: each step spans three frame periods, so steps are ~3x longer and turn
#: ~3x more; more of them exceed 6 cm or 1 deg.
ex01_3_prediction = "up"

# ----------------------------------------------------------------------------------- 02 noise


def ex02_1(points: np.ndarray, mu: float, sigma: float, p: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The thesis's mask noise with numpy only, in voxslam's documented draw order: N uniforms,
    then N x 3 normals (drawn for every point). Returns ``(noisy points, touched mask)``."""
    rng = np.random.default_rng(seed)
    touched = rng.random(len(points)) < p
    offsets = rng.normal(mu, sigma, size=points.shape)
    noisy = points.copy()
    noisy[touched] += offsets[touched]
    return noisy, touched


def ex02_2(sigma: float) -> float:
    """Depth (m) beyond 0.4 m at which the Kinect model ``0.0012 + 0.0019 (z - 0.4)^2`` reaches
    ``sigma`` (m): the inverse of the model."""
    return 0.4 + math.sqrt((sigma - 0.0012) / 0.0019)


def ex02_3_prediction(p_from: float, p_to: float) -> float:
    """Factor by which the spread of the fraction touched grows from ``p_from`` to ``p_to``:
    the fraction is a binomial proportion, std ``sqrt(p (1 - p) / n)``, so the factor is
    ``sqrt(p_to (1 - p_to) / (p_from (1 - p_from)))`` (5/3 from 0.1 to 0.5), whatever ``n``."""
    return math.sqrt(p_to * (1 - p_to) / (p_from * (1 - p_from)))

# ---------------------------------------------------------------------------- 03 localization


def ex03_1(normals: np.ndarray, weights: np.ndarray | None = None,
           threshold: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Degeneracy test: eigenvalues (ascending) of the weighted mean ``n n^T`` of (N, 3) unit
    normals, and the (3, K) eigenvectors whose eigenvalue is below ``threshold`` (the weak
    translation axes)."""
    w = np.ones(len(normals)) if weights is None else np.asarray(weights, dtype=float)
    mean_nnt = (normals * w[:, None]).T @ normals / w.sum()
    lam, vec = np.linalg.eigh(mean_nnt)
    return lam, vec[:, lam < threshold]


def ex03_2(points_world: np.ndarray, map_points: np.ndarray, match_distance: float) -> float:
    """Novelty ratio ``1 - matched / sampled``: the fraction of points with no map point closer
    than ``match_distance`` (m)."""
    from scipy.spatial import cKDTree

    if len(map_points) == 0:
        return 1.0
    d, _ = cKDTree(map_points).query(points_world)
    return float(np.mean(d >= match_distance))


#: Frame-to-frame acceptance needs fitness, RMSE, step length and angle all within bounds; on
#: this sequence the 2 cm RMSE bound is the one that fails (the inlier RMSE of a pair is
#: ~2-3 cm), so loosening it accepts many more frames; the angle bound is not what rejects them.
ex03_3_prediction = {"thesis.max_rmse": "more", "thesis.max_step_angle_deg": "same"}

# -------------------------------------------------------------------------------- 04 mapping


def ex04_1(prob_hit: float, prob_miss: float, clamp_max: float, threshold: float = 0.5) -> int:
    """Misses that turn a cell at the upper clamp free: the smallest k with
    ``logit(clamp_max) + k logit(prob_miss) <= logit(threshold)`` (occupied means strictly above).
    ``prob_hit`` does not matter once the cell is clamped."""
    logit = lambda p: math.log(p / (1 - p))  # noqa: E731
    return math.floor((logit(clamp_max) - logit(threshold)) / -logit(prob_miss)) + 1


#: |logit(0.45)| = 0.2007: 3.476 / 0.2007 = 17.3, so 18 misses (twice as many as at 0.4).
ex04_2_prediction = 18


def ex04_3(origin: np.ndarray, end: np.ndarray, voxel_size: float) -> int:
    """Cells a ray visits (origin's cell to endpoint's, both included) when it crosses no edge or
    corner exactly: one per boundary crossed on each axis, plus the first cell."""
    o = np.floor(np.asarray(origin) / voxel_size)
    e = np.floor(np.asarray(end) / voxel_size)
    return int(1 + np.abs(e - o).sum())

# ----------------------------------------------------------------------------- 05 validation


#: Umeyama's SE(3) alignment minimises the RMSE over all rigid motions, the identity
#: ("none") among them, so ATE(se3) <= ATE(none); Sim(3) also frees the scale, so
#: ATE(sim3) <= ATE(se3). Largest first:
ex05_1_prediction = ["none", "se3", "sim3"]


def ex05_2(est: np.ndarray, ref: np.ndarray, delta: int) -> float:
    """RPE translation RMSE (m) over ``delta`` frames, consecutive non-overlapping pairs
    ``(0, delta), (delta, 2 delta), ...`` (evo's default)."""
    inv = np.linalg.inv
    i = np.arange(0, len(est), delta)
    a, b = i[:-1], i[1:]
    err = inv(inv(ref[a]) @ ref[b]) @ (inv(est[a]) @ est[b])
    return float(np.sqrt(np.mean(np.sum(err[:, :3, 3] ** 2, axis=1))))


def ex05_3(d_est_to_ref: np.ndarray, d_ref_to_est: np.ndarray, taus) -> np.ndarray:
    """F-score at every tolerance of ``taus`` (m) from the nearest-neighbour distances both ways
    (a point counts when its distance is strictly below tau)."""
    taus = np.asarray(taus, dtype=float)[:, None]
    precision = np.mean(d_est_to_ref[None, :] < taus, axis=1)
    recall = np.mean(d_ref_to_est[None, :] < taus, axis=1)
    total = precision + recall
    return np.where(total > 0, 2 * precision * recall / np.where(total > 0, total, 1), 0.0)

# -------------------------------------------------------------------------- 06 loop closure


def ex06_1(claimed_j_T_i: np.ndarray, gt_pose_i: np.ndarray, gt_pose_j: np.ndarray) -> tuple[float, float]:
    """Disagreement of a loop's relative pose with ground truth: the size ``(m, deg)`` of
    ``inv(gt_rel) @ claimed`` with ``gt_rel = inv(G_j) @ G_i``."""
    gt_rel = np.linalg.inv(gt_pose_j) @ gt_pose_i
    err = np.linalg.inv(gt_rel) @ claimed_j_T_i
    cos = (np.trace(err[:3, :3]) - 1.0) / 2.0
    return float(np.linalg.norm(err[:3, 3])), float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


#: A smaller search radius keeps only the candidates that were already inside it: never more.
ex06_2_prediction = "shrink"

# -------------------------------------------------------------------------------- 07 sweeps


def ex07_1(values, level: float = 0.95) -> tuple[float, float, float]:
    """Mean and Student-t confidence interval of the mean of ``values`` (n > 1):
    ``mean -/+ t_{(1 + level)/2, n-1} s / sqrt(n)`` with the sample std-dev ``s`` (ddof 1)."""
    from scipy import stats

    v = np.asarray(values, dtype=float)
    n = len(v)
    half = stats.t.ppf(0.5 + level / 2, n - 1) * v.std(ddof=1) / math.sqrt(n)
    return float(v.mean()), float(v.mean() - half), float(v.mean() + half)


def ex07_2(configs, sigmas, seeds) -> int:
    """Cells a re-run plans after adding one seed: one per config and sigma (the cells of the
    other seeds are already in the table and are skipped)."""
    return len(configs) * len(sigmas)


def ex07_3(n_from: int, n_to: int) -> float:
    """Factor by which the 95 % half-width shrinks from ``n_from`` to ``n_to`` seeds at the same
    sample std-dev: ``(t_{n_to - 1} / sqrt(n_to)) / (t_{n_from - 1} / sqrt(n_from))`` — 0.28 from 2
    to 3 seeds (t = 12.7 with one degree of freedom, 4.30 with two)."""
    from scipy import stats

    def half(n):
        return stats.t.ppf(0.975, n - 1) / math.sqrt(n)

    return float(half(n_to) / half(n_from))

# ----------------------------------------------------------------------- 08 map localization


def ex08_1(world_T_map: np.ndarray, estimates: np.ndarray, ground_truth: np.ndarray) -> np.ndarray:
    """Position errors (m) of poses estimated in a saved map (``estimates`` (N, 4, 4)
    ``map_T_sensor``) against ``ground_truth`` (N, 4, 4) ``world_T_sensor``, through the map's
    anchor only: ``|R p_est + t - p_gt|`` with ``world_T_map = [R t]``."""
    world = estimates[:, :3, 3] @ world_T_map[:3, :3].T + world_T_map[:3, 3]
    return np.linalg.norm(world - ground_truth[:, :3, 3], axis=1)


#: a higher fitness threshold can only reject more frames: ``decide`` picks the same best
#: hypothesis whatever the threshold and accepts it when every test passes, so with a stricter
#: test the fixes (and the false ones among them) can only become fewer or stay
ex08_2_prediction = "fewer or the same"
