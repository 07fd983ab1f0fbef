"""The keyframe pose graph and its robust optimisation (Open3D, Levenberg–Marquardt + line process).

Nodes are keyframe poses ``world_T_node`` (4x4). An edge ``(source, target)`` carries the
measured relative pose ``target_T_source`` (it maps source-frame points into the target
frame: ``inv(P_target) @ P_source`` for perfect poses) and a 6x6 information matrix in
Open3D's convention (rotation first, then translation; from
:func:`information_matrix`, ``[-[p]x | I]^T [-[p]x | I]`` summed over correspondences, so
its (5, 5) entry is the number of correspondences).

Odometry edges (consecutive keyframes) are *certain*; loop edges are *uncertain*: the
optimiser gives each a line-process confidence ``l = (mu / (mu + e^T Λ e))^2`` with
``mu = preference_loop_closure x max_correspondence_distance^2 x mean #correspondences``
(Choi et al., CVPR 2015), drops the loop edges whose ``l`` falls below
``edge_prune_threshold`` and optimises again. In words: a loop edge survives when, after
optimisation, the graph disagrees with it by less than about
``max_correspondence_distance`` per point; a wrong loop that contradicts the odometry
chain is pruned.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from ..core.errors import InputError

__all__ = ["PoseGraph", "Edge", "OptimizationResult", "information_matrix", "optimize"]

_reg = o3d.pipelines.registration


def information_matrix(source_points: np.ndarray, target_points: np.ndarray, target_T_source: np.ndarray,
                       max_distance: float) -> np.ndarray:
    """6x6 information of a relative pose from the correspondences of two clouds.

    Args:
        source_points: (N, 3) source cloud in its own (sensor) frame (m).
        target_points: (M, 3) target cloud in its own frame (m).
        target_T_source: 4x4 relative pose that maps source points into the target frame.
        max_distance: correspondence distance (m).
    Returns:
        (6, 6) float64 information matrix (Open3D order: rotation, translation); zeros when
        the clouds do not overlap.
    """
    src = np.asarray(source_points, dtype=np.float64).reshape(-1, 3)
    tgt = np.asarray(target_points, dtype=np.float64).reshape(-1, 3)
    info = np.zeros((6, 6))
    if len(src) == 0 or len(tgt) == 0:
        return info
    t = np.asarray(target_T_source, dtype=np.float64)
    d, idx = cKDTree(tgt).query(src @ t[:3, :3].T + t[:3, 3], k=1, distance_upper_bound=float(max_distance))
    p = tgt[idx[np.isfinite(d)]]
    # Open3D's GetInformationMatrixFromPointClouds, in a fixed summation order: per matched
    # target point p, G = [-[p]x, I] (3x6), information = sum G^T G.
    x, y, z = p[:, 0].sum(), p[:, 1].sum(), p[:, 2].sum()
    info[:3, :3] = np.sum(p * p, axis=None) * np.eye(3) - p.T @ p
    info[:3, 3:] = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    info[3:, :3] = info[:3, 3:].T
    info[3:, 3:] = len(p) * np.eye(3)
    return info


@dataclass
class Edge:
    """A constraint between two nodes.

    Attributes:
        source, target: node ids.
        transformation: 4x4 ``target_T_source`` (maps source-frame points to the target frame).
        information: 6x6 information matrix (Open3D order).
        loop: a loop-closure edge (uncertain: may be pruned) rather than odometry.
    """

    source: int
    target: int
    transformation: np.ndarray
    information: np.ndarray
    loop: bool = False


@dataclass
class OptimizationResult:
    """Outcome of :func:`optimize`.

    Attributes:
        poses: (N, 4, 4) optimised ``world_T_node``; node ``reference_node`` keeps its pose.
        kept: per input edge, whether it survived (odometry edges always do).
        confidence: per input edge, the line-process confidence at the returned poses
            (Open3D's formula, recomputed here; 1.0 for odometry edges). Open3D prunes with
            the confidence after its first pass, so a kept edge can show a value slightly
            below ``edge_prune_threshold`` and vice versa.
    """

    poses: np.ndarray
    kept: np.ndarray
    confidence: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass
class PoseGraph:
    """Keyframe poses and the edges between them (numpy; Open3D only inside :func:`optimize`)."""

    poses: list[np.ndarray] = field(default_factory=list)
    edges: list[Edge] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.poses)

    def add_node(self, pose: np.ndarray) -> int:
        """Append a node at ``world_T_node`` ``pose``; returns its id."""
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise InputError(f"a pose-graph node needs a finite 4x4 pose, got shape {pose.shape}")
        self.poses.append(pose.copy())
        return len(self.poses) - 1

    def add_edge(self, source: int, target: int, transformation: np.ndarray, information: np.ndarray,
                 loop: bool = False) -> Edge:
        """Add a constraint; ``transformation`` is ``target_T_source``."""
        n = len(self.poses)
        if not (0 <= source < n and 0 <= target < n) or source == target:
            raise InputError(f"edge ({source}, {target}) must join two different nodes of the {n} in the graph")
        info = np.asarray(information, dtype=np.float64)
        if info.shape != (6, 6) or not np.isfinite(info).all():
            raise InputError(f"edge ({source}, {target}): information must be a finite 6x6 matrix")
        edge = Edge(int(source), int(target), np.asarray(transformation, dtype=np.float64).copy(), info.copy(),
                    bool(loop))
        self.edges.append(edge)
        return edge

    @property
    def loop_edges(self) -> list[Edge]:
        return [e for e in self.edges if e.loop]

    def optimize(self, **options) -> OptimizationResult:
        """:func:`optimize` on this graph (the graph itself is not modified)."""
        return optimize(self, **options)


def _to_open3d(graph: PoseGraph) -> _reg.PoseGraph:
    pg = _reg.PoseGraph()
    for pose in graph.poses:
        pg.nodes.append(_reg.PoseGraphNode(pose))
    for e in graph.edges:
        pg.edges.append(_reg.PoseGraphEdge(e.source, e.target, e.transformation, e.information, uncertain=e.loop))
    return pg


def _line_process_confidence(graph: PoseGraph, poses: np.ndarray, max_correspondence_distance: float,
                             preference_loop_closure: float) -> np.ndarray:
    """Open3D's line-process confidence of each edge for the given node poses (1 for odometry)."""
    if not graph.edges:
        return np.zeros(0)
    mean_corr = float(np.mean([e.information[5, 5] for e in graph.edges]))
    mu = preference_loop_closure * max_correspondence_distance ** 2 * mean_corr
    out = np.ones(len(graph.edges))
    for k, e in enumerate(graph.edges):
        if not e.loop:
            continue
        # misalignment of the edge in Open3D's 6-vector (rotation, translation), small-angle
        err = np.linalg.inv(e.transformation) @ np.linalg.inv(poses[e.target]) @ poses[e.source]
        rot = err[:3, :3]
        vec = np.concatenate([[rot[2, 1], rot[0, 2], rot[1, 0]], err[:3, 3]])
        r2 = float(vec @ e.information @ vec)
        out[k] = (mu / (mu + r2)) ** 2 if mu + r2 > 0 else 1.0
    return out


def optimize(graph: PoseGraph, *, max_correspondence_distance: float = 0.075, edge_prune_threshold: float = 0.25,
             preference_loop_closure: float = 1.0, reference_node: int = 0, max_iterations: int = 100
             ) -> OptimizationResult:
    """Robust pose-graph optimisation (Open3D ``global_optimization``, Levenberg–Marquardt).

    Args:
        graph: the graph (not modified).
        max_correspondence_distance: sets the line-process scale ``mu`` (m), the
            correspondence distance the loop information matrices were computed with.
        edge_prune_threshold: loop edges with a line-process confidence below this are
            removed before the second optimisation pass (Open3D default 0.25).
        preference_loop_closure: scales ``mu``: larger trusts loop edges more.
        reference_node: this node keeps its pose (the gauge).
        max_iterations: Levenberg–Marquardt iterations per pass.
    Returns:
        :class:`OptimizationResult`. A graph without loop edges returns its poses unchanged.
    """
    n = len(graph.poses)
    poses0 = np.array(graph.poses) if n else np.zeros((0, 4, 4))
    if n == 0 or not graph.loop_edges:
        return OptimizationResult(poses0.copy(), np.ones(len(graph.edges), dtype=bool), np.ones(len(graph.edges)))
    pg = _to_open3d(graph)
    option = _reg.GlobalOptimizationOption(max_correspondence_distance=float(max_correspondence_distance),
                                           edge_prune_threshold=float(edge_prune_threshold),
                                           preference_loop_closure=float(preference_loop_closure),
                                           reference_node=int(reference_node))
    criteria = _reg.GlobalOptimizationConvergenceCriteria()
    criteria.max_iteration = int(max_iterations)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        _reg.global_optimization(pg, _reg.GlobalOptimizationLevenbergMarquardt(), criteria, option)
    poses = np.array([np.asarray(node.pose, dtype=np.float64) for node in pg.nodes])
    if not np.isfinite(poses).all():  # never let a failed solve out: keep the input poses
        return OptimizationResult(poses0.copy(), np.array([not e.loop for e in graph.edges]),
                                  np.zeros(len(graph.edges)))
    surviving = {(e.source_node_id, e.target_node_id) for e in pg.edges if e.uncertain}
    kept = np.array([(not e.loop) or ((e.source, e.target) in surviving) for e in graph.edges])
    confidence = _line_process_confidence(graph, poses, max_correspondence_distance, preference_loop_closure)
    return OptimizationResult(poses, kept, confidence)
