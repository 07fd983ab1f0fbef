"""Loop closure around any localizer: keyframe pose graph, loop verification, correction.

:class:`LoopClosingLocalizer` wraps a base localizer (thesis or improved odometry) and
leaves it untouched: ``step`` delegates to it, then

1. **keyframes (graph nodes)**: the first usable frame, then every frame whose odometry
   pose moved more than ``node_distance`` or rotated more than :data:`NODE_ANGLE_DEG` from the
   last node's. The graph keeps its own keyframes, independent of the odometry's (which
   serve its map and tracking); this keeps the graph's density, and so the cost of the
   loop search and of the optimiser, fixed per metre of path. A node stores its frame's
   cloud downsampled at ``map.voxel_size`` and thinned to at most :data:`MAX_NODE_POINTS`
   points, in the sensor frame;
   consecutive nodes are joined by an odometry edge (their odometry relative pose, with
   the information matrix of their two clouds);
2. **loops**: each new node looks for candidates (:mod:`.detection`), ranks the nearest
   :data:`CANDIDATE_POOL` x :data:`~.detection.MAX_CANDIDATES` of them by predicted overlap,
   verifies at most ``MAX_CANDIDATES`` of them (:mod:`.verification`) and, on the first accepted one,
   adds a loop edge (uncertain, prunable);
3. **optimisation**: with ``optimize = "online"`` the graph is optimised every time a loop
   is accepted, so later candidates are searched around corrected poses and the returned
   poses are corrected from then on (the base localizer keeps tracking in its own frame;
   each returned pose is ``corrected_node @ inv(odometry_node) @ odometry_frame``). With
   ``"end"`` the returned per-frame poses are the base's and the graph is optimised once,
   in :meth:`finish`. Both end with a final optimisation in :meth:`finish`;
4. **correction** (:meth:`finish`): every frame's pose follows its keyframe, blended with
   the next keyframe's correction by the share of the path between them covered (no step at
   a keyframe; :func:`.correction.propagate_corrections`). :meth:`finish` returns a
   :class:`~voxslam.localization.base.FinishResult`: the corrected per-frame ``poses``,
   ``rebuild_map`` (some loop was accepted: the pipeline, which owns the voxel map and kept
   the map updates because :attr:`LoopClosingLocalizer.corrects_poses` is true, rebuilds it
   at the corrected poses with :func:`.correction.rebuild_map`) and ``loops``, the
   :class:`~voxslam.loops.report.LoopClosureReport` (odometry poses, loop records, counts,
   the graph, the time spent).

The wrapper never touches the voxel map: it passes the pipeline's read-only view on to the
base (:meth:`LoopClosingLocalizer.attach_map`) and forwards the base's map updates.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..core import se3
from ..core.config import Config
from ..core.frame import Frame
from ..localization.base import FinishResult, StepResult
from ..localization.registration import pose_distance
from .correction import propagate_corrections
from .detection import MAX_CANDIDATES, drift_allowance, loop_candidates, rank_candidates
from .graph import PoseGraph, information_matrix
from .report import LoopClosureReport, LoopGraphSummary, LoopRecord, LoopStatus
from .verification import FINE_DISTANCE_FACTOR, LoopCheck, NodeCloud, make_node_cloud, verify_loop

__all__ = ["LoopClosingLocalizer", "LOOP_STAGES", "MIN_NODE_POINTS"]

#: Timing keys this wrapper adds to ``StepResult.timings`` (s).
LOOP_STAGES = ("loop_node", "loop_verify", "loop_optimize")

#: A frame with fewer points than this after downsampling does not become a graph node.
MIN_NODE_POINTS = 50

#: The nearest ``CANDIDATE_POOL x max_candidates`` candidates are ranked by predicted overlap
#: (bounds the per-keyframe search cost on long sequences that revisit a place many times).
CANDIDATE_POOL = 5

#: Fixed settings of the loop-closing wrapper (formerly ``loop_closure.*`` config keys, with
#: the values of the shipped configs). It reads no other section's fields but
#: ``map.voxel_size`` (the keyframe clouds' voxel) and ``seed``.
NODE_ANGLE_DEG = 10.0            #: a frame becomes a graph keyframe when it rotated more than this (deg) ...
MAX_NODE_POINTS = 4000           #: keyframe clouds are thinned (seeded) to at most this many points
EDGE_PRUNE_THRESHOLD = 0.25      #: the optimiser drops loop edges whose line-process confidence falls below this
PREFERENCE_LOOP_CLOSURE = 1.0    #: line-process scale: larger keeps more loop edges
OPTIMIZER_MAX_ITERATIONS = 100   #: Levenberg-Marquardt iterations per optimisation pass


@dataclasses.dataclass
class _Node:
    pos: int              # position of its frame in the run (0-based)
    index: int            # the frame's index
    path: float           # odometry path length travelled up to it (m)
    cloud: NodeCloud


class LoopClosingLocalizer:
    """Adds keyframe loop closure and pose-graph optimisation to ``base``.

    Args:
        base: a :class:`~voxslam.localization.base.Localizer`.
        config: the configuration; ``config.loop_closure`` holds the settings.

    Attributes:
        graph: the :class:`~voxslam.loops.graph.PoseGraph` (node poses are the current,
            possibly corrected, estimates).
        loops: :class:`~voxslam.loops.report.LoopRecord` per verified candidate so far.
        corrects_poses: ``True``: :meth:`finish` returns corrected poses.
    """

    corrects_poses = True

    def __init__(self, base, config: Config | None = None):
        self.base = base
        self.config = config or Config()
        self.cfg = self.config.loop_closure
        self.voxel = float(self.config.map.voxel_size)   # the keyframe clouds' voxel
        self.graph = PoseGraph()
        self.loops: list[LoopRecord] = []
        self._nodes: list[_Node] = []
        self._odometry: list[np.ndarray] = []        # base pose per frame position
        self._frame_node: list[int] = []             # node each frame position is attached to
        self._indices: list[int] = []
        self._travel = 0.0
        self._time = 0.0
        self._cpu = 0.0
        self._candidates_seen = 0                   # candidates dropped by the overlap gate

    # ----------------------------------------------------------------- delegation
    def attach_map(self, voxel_map) -> None:
        """Pass the pipeline's read-only map view on to the base (the graph does not use it)."""
        self.base.attach_map(voxel_map)

    def __getattr__(self, name):  # keyframes, details, ... of the base
        if name == "base":
            raise AttributeError(name)
        return getattr(self.base, name)

    # --------------------------------------------------------------------- step
    def step(self, frame: Frame) -> StepResult:
        """Delegate to the base, then update the graph (see the module docstring)."""
        res = self.base.step(frame)
        t0, c0 = time.perf_counter(), time.process_time()
        timings = {k: 0.0 for k in LOOP_STAGES}
        pos = len(self._odometry)
        odo = np.asarray(res.pose, dtype=np.float64).copy()
        if self._odometry:
            self._travel += float(np.linalg.norm(odo[:3, 3] - self._odometry[-1][:3, 3]))
        self._odometry.append(odo)
        self._indices.append(int(frame.index))
        if not res.flagged and self._wants_node(odo):
            t1 = time.perf_counter()
            seed = int(np.random.SeedSequence([self.config.seed, frame.index]).generate_state(1)[0])
            cloud = make_node_cloud(frame.points, self.voxel, MAX_NODE_POINTS, seed=seed)
            timings["loop_node"] = time.perf_counter() - t1
            if len(cloud) >= MIN_NODE_POINTS:
                self._add_node(pos, int(frame.index), odo, cloud, timings)
        self._frame_node.append(len(self._nodes) - 1 if self._nodes else -1)
        out = res
        if self.cfg.optimize == "online" and self._nodes and self.graph.loop_edges:
            out = dataclasses.replace(res, pose=self._estimate(pos))
        out.timings = {**res.timings, **timings}
        self._time += time.perf_counter() - t0
        self._cpu += time.process_time() - c0
        return out

    def _wants_node(self, odo: np.ndarray) -> bool:
        if not self._nodes:
            return True
        d, a = pose_distance(self._odometry[self._nodes[-1].pos], odo)
        return d > self.cfg.node_distance or a > NODE_ANGLE_DEG

    def _estimate(self, pos: int) -> np.ndarray:
        """Current best pose of frame ``pos``: its node's estimate, then odometry."""
        k = self._frame_node[pos]
        if k < 0:
            return self._odometry[pos].copy()
        node = self._nodes[k]
        return self.graph.poses[k] @ se3.inverse(self._odometry[node.pos]) @ self._odometry[pos]

    # --------------------------------------------------------------------- graph
    def _add_node(self, pos: int, index: int, odo: np.ndarray, cloud: NodeCloud, timings: dict) -> None:
        t1 = time.perf_counter()
        fine = FINE_DISTANCE_FACTOR * self.voxel
        node = _Node(pos, index, self._travel, cloud)
        if not self._nodes:
            self.graph.add_node(odo)
        else:
            prev_id = len(self._nodes) - 1
            prev = self._nodes[prev_id]
            rel = se3.inverse(self._odometry[prev.pos]) @ odo          # prev_T_new
            self.graph.add_node(self.graph.poses[prev_id] @ rel)
            info = information_matrix(cloud.points, prev.cloud.points, rel, fine)
            if info[5, 5] < 6:  # consecutive views without overlap: keep the chain connected, weakly
                info = np.eye(6)
            self.graph.add_edge(prev_id + 1, prev_id, rel, info, loop=False)
        self._nodes.append(node)
        timings["loop_node"] += time.perf_counter() - t1
        self._search_loops(len(self._nodes) - 1, timings)

    def _search_loops(self, i: int, timings: dict) -> None:
        t1 = time.perf_counter()
        poses = np.array(self.graph.poses)
        path = np.array([n.path for n in self._nodes])
        ids = loop_candidates(poses, path, i, self.cfg, limit=CANDIDATE_POOL * MAX_CANDIDATES)
        guesses = {j: se3.inverse(poses[j]) @ poses[i] for j in ids}
        allowances = {j: drift_allowance(path[i] - path[j], self.cfg) for j in ids}
        ranked = rank_candidates(self._nodes[i].cloud, {j: self._nodes[j].cloud for j in ids}, guesses,
                                 allowances, self.cfg, self.voxel)
        accepted = False
        for j, _, _ in ranked:
            seed = int(np.random.SeedSequence([self.config.seed, i, j]).generate_state(1)[0])
            check = verify_loop(self._nodes[i].cloud, self._nodes[j].cloud, guesses[j], allowances[j], self.cfg,
                                self.voxel, seed=seed)
            self.loops.append(self._record(i, j, check))
            if check.accepted:
                self.graph.add_edge(i, j, check.transformation, check.information, loop=True)
                accepted = True
                break
        self._candidates_seen += len(ids) - len(ranked)
        timings["loop_verify"] += time.perf_counter() - t1
        if accepted and self.cfg.optimize == "online":
            t2 = time.perf_counter()
            self._optimize()
            timings["loop_optimize"] += time.perf_counter() - t2

    def _record(self, i: int, j: int, check: LoopCheck) -> LoopRecord:
        ni, nj = self._nodes[i], self._nodes[j]
        return LoopRecord.from_check(check, node_i=i, node_j=j, frame_i=ni.index, frame_j=nj.index, pos_i=ni.pos,
                                     pos_j=nj.pos, path_m=ni.path - nj.path)

    def _optimize(self):
        result = self.graph.optimize(max_correspondence_distance=FINE_DISTANCE_FACTOR * self.voxel,
                                     edge_prune_threshold=EDGE_PRUNE_THRESHOLD,
                                     preference_loop_closure=PREFERENCE_LOOP_CLOSURE, reference_node=0,
                                     max_iterations=OPTIMIZER_MAX_ITERATIONS)
        self.graph.poses = [p.copy() for p in result.poses]
        # mark pruned loops (they stay in the graph: a later pass may accept them again)
        loop_ids = [k for k, e in enumerate(self.graph.edges) if e.loop]
        by_pair = {(r.node_i, r.node_j): r for r in self.loops if r.status in (LoopStatus.ACCEPTED, LoopStatus.PRUNED)}
        for k in loop_ids:
            e = self.graph.edges[k]
            rec = by_pair.get((e.source, e.target))
            if rec is not None:
                rec.status = LoopStatus.ACCEPTED if result.kept[k] else LoopStatus.PRUNED
                rec.confidence = float(result.confidence[k])
        return result

    # ------------------------------------------------------------------- finish
    def finish(self) -> FinishResult:
        """Final optimisation and per-frame correction (see the module docstring)."""
        base = self.base.finish()
        if base.poses is not None:  # a base that corrects its own poses: use them as the odometry
            self._odometry = [np.asarray(p, dtype=np.float64) for p in base.poses]
        t0, c0 = time.perf_counter(), time.process_time()
        odometry = np.array(self._odometry) if self._odometry else np.zeros((0, 4, 4))
        node_pos = [n.pos for n in self._nodes]
        graph_before = np.array([odometry[p] for p in node_pos]) if node_pos else np.zeros((0, 4, 4))
        n_loops = len(self.graph.loop_edges)
        if n_loops:
            self._optimize()
        node_after = np.array(self.graph.poses) if node_pos else np.zeros((0, 4, 4))
        # frames before the first node (unusable first frames) follow node 0, the fixed reference
        frame_nodes = np.maximum(np.array(self._frame_node, dtype=np.int64), 0)
        if n_loops and len(odometry) and node_pos:
            corrected = propagate_corrections(odometry, frame_nodes, graph_before, node_after, np.array(node_pos))
        else:
            corrected = odometry.copy()
        n_accepted = sum(r.status == LoopStatus.ACCEPTED for r in self.loops)
        self._time += time.perf_counter() - t0
        self._cpu += time.process_time() - c0
        report = LoopClosureReport(
            poses_before_loops=odometry, loops=self.loops, accepted=n_accepted,
            rejected=len(self.loops) - n_accepted, candidates_gated=self._candidates_seen, nodes=node_pos,
            graph=LoopGraphSummary(graph_before, node_after, [(e.source, e.target, bool(e.loop)) for e in self.graph.edges]),
            time_s=self._time, cpu_s=self._cpu)
        return FinishResult(poses=corrected, rebuild_map=n_accepted > 0, loops=report)
