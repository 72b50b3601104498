"""superquadric_node: multi-view point clouds -> /object/superquadric (thin adapter over core.superquadric).

Subscribes
  /camera/points   sensor_msgs/PointCloud2 (world frame), the views of the shape exploration
  /gripper/action  cmlf_msgs/InteractionAction (palpation onset closes the exploration)
Publishes
  /object/superquadric         cmlf_msgs/Superquadric (reliable, transient local)
  /object/superquadric/marker  visualization_msgs/Marker TRIANGLE_LIST mesh (transient local)
  /object/initial_pose         geometry_msgs/PoseStamped, world <- object at the fit (transient local)
  /diagnostics

The views of one exploration phase are accumulated; the fit runs when the first non-IDLE
action arrives (palpation onset) or when no new view came for `quiet_time_s` (node clock,
so sim time under replay; a wall-clock fallback fires too if /clock stops). Views that
arrive after a fit, outside an episode, start a new exploration.

Episodes: a cloud or action stamped back in time (a new bag, a replay --loop) starts a new
episode epoch (``core.step_gate.EpisodeEpochs``): the views, the fit state and the phase are
reset, logged and counted (``episode_resets``); late messages of the old epoch are dropped
and counted (``stale``). A view stamped more than one episode after the fitted ones (stamps
jumped forward: a later recording) starts a new exploration too. A fit from fewer views than ``exploration_views``, or an episode
joined after its exploration, is logged and counted (``missed_views``, ``missed_explorations``).
"""
from __future__ import annotations

import time

import numpy as np
import scipy.spatial  # noqa: F401  (the fit's outlier rejection needs it: loaded at start-up, not at the first fit)
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from geometry_msgs.msg import PoseStamped, Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker

from cmlf_msgs.msg import InteractionAction, Superquadric

from ..core.step_gate import EpisodeEpochs
from ..core.step_grid import NUM_STEPS, step_time_ns
from ..core.superquadric_geometry import superquadric_mesh
from ..core.visual_observer import fit_exploration_clouds
from .arrays import pointcloud2_to_xyz
from .conversions import fit_to_msg, matrix_to_pose_msg, matrix_to_pose_stamped, ns_to_stamp, stamp_to_ns
from .diagnostics import Diagnostics, ThrottledWarner
from .params import RELIABLE_INPUTS_PARAM, Param, declare_parameters
from .qos import action_qos, input_qos, latched_qos
from .runtime import create_wall_timer, now_ns, run_node, watch_clock_jumps

# An exploration view stamped more than one episode after the last one starts a new exploration.
EPISODE_SPAN_NS = step_time_ns(0, NUM_STEPS)

CLASS_COLORS = {
    "cylinder": (0.2, 0.6, 1.0), "ellipsoid": (1.0, 0.6, 0.2), "cube": (0.3, 0.9, 0.3),
    "cuboid": (0.9, 0.3, 0.9), "hexagonal_prism": (1.0, 0.9, 0.2),
}


def fit_to_marker(fit, stamp_ns: int, frame_id: str, alpha: float = 0.6) -> Marker:
    mk = Marker()
    mk.header.stamp = ns_to_stamp(stamp_ns)
    mk.header.frame_id = frame_id
    mk.ns = "superquadric"
    mk.id = 0
    mk.type = Marker.TRIANGLE_LIST
    mk.action = Marker.ADD
    mk.pose = matrix_to_pose_msg(fit.T_world_obj)
    mk.scale.x = mk.scale.y = mk.scale.z = 1.0
    r, g, b = CLASS_COLORS.get(fit.shape_class, (0.7, 0.7, 0.7))
    mk.color = ColorRGBA(r=r, g=g, b=b, a=float(alpha))
    mk.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in superquadric_mesh(fit)]
    mk.text = fit.shape_class
    return mk


class SuperquadricNode(Node):
    def __init__(self):
        super().__init__("superquadric_node")
        P = Param
        self.p = declare_parameters(self, {
            "points_topic": P("/camera/points", "input point clouds (world frame)", read_only=True),
            "reliable_inputs": RELIABLE_INPUTS_PARAM,
            "action_topic": P("/gripper/action", "gripper actions (palpation onset ends the exploration)", read_only=True),
            "world_frame": P("world", "expected frame_id of the clouds and of the outputs"),
            "table_z": P(0.0, "height of the support plane in the world frame (m)", min=-5.0, max=5.0),
            "quiet_time_s": P(1.0, "fit when no new view arrived for this long (s)", min=0.05, max=60.0),
            "onset_settle_s": P(0.2, "fit this long (wall) after palpation onset and the last view, so views still in flight are included (s)", min=0.0, max=10.0),
            "exploration_views": P(0, "fit as soon as this many views of one exploration arrived (the rig's "
                                      "exploration plan; 0 = unknown: fit at palpation onset or after the quiet "
                                      "time). Later views of the episode are counted as dropped", min=0, max=1000),
            "min_points": P(200, "minimum accumulated points for a fit", min=30, max=10_000_000),
            "max_views": P(16, "views kept per exploration (oldest dropped)", min=1, max=1000),
            "max_points": P(3000, "points subsampled for the fit", min=100, max=1_000_000),
            "marker_alpha": P(0.6, "RViz mesh transparency", min=0.0, max=1.0),
            "seed": P(0, "subsampling seed (deterministic fits)", min=0, max=2**31 - 1),
        })
        self.diag = Diagnostics(self, counters=("received", "dropped", "repaired", "rejected", "fits", "fit_failures",
                                                "episode_resets", "stale", "clock_jumps", "missed_views",
                                                "missed_explorations"))
        self.warn = ThrottledWarner(self)
        self._clock_jumps = watch_clock_jumps(self, self.diag)
        self.epochs = EpisodeEpochs()
        self._reset_state()
        self.pub_sq = self.create_publisher(Superquadric, "/object/superquadric", latched_qos(1))
        self.pub_marker = self.create_publisher(Marker, "/object/superquadric/marker", latched_qos(1))
        self.pub_pose = self.create_publisher(PoseStamped, "/object/initial_pose", latched_qos(1))
        self.create_subscription(PointCloud2, self.p.points_topic, self.on_points,
                                 input_qos(bool(self.p.reliable_inputs), 20))
        self.create_subscription(InteractionAction, self.p.action_topic, self.on_action,
                                 action_qos(bool(self.p.reliable_inputs)))
        create_wall_timer(self, 0.05, self.on_timer)

    def _reset_state(self) -> None:
        """Everything one episode leaves behind."""
        self.views: list[np.ndarray] = []
        self.last_view_ns = None
        self.last_view_wall = None
        self.last_stamp_ns = 0
        self.last_view_stamp: int | None = None   # stamp of the newest view (ns)
        self.fitted = False          # the current exploration has been fitted
        self.episode_active = False
        self.interaction_over = False   # the fitted exploration's episode has ended (IDLE again)
        self.onset_wall: float | None = None
        self.fit = None

    # ----------------------------------------------------------------- episodes
    def _current(self, stream: str, topic: str, stamp_ns: int) -> bool:
        """Route a message by its episode epoch: True to use it. A stream gone back in time
        starts a new epoch at once (this node has no step output to finish first)."""
        got = self.epochs.classify(stream, stamp_ns)
        if got == "stale":
            self.diag.inc("stale")
            self.warn.warn(f"stale_{stream}", f"{topic} stamped {stamp_ns} ns belongs to an episode before the "
                                              f"current one: ignored (counted as stale)")
            return False
        if got == "next":
            self.epochs.advance()
            self._reset_state()
            self.diag.inc("episode_resets")
            self.get_logger().info(f"{topic} went back in time (stamp {stamp_ns} ns): new episode epoch "
                                   f"{self.epochs.epoch}, views and fit state reset")
        return True

    # ----------------------------------------------------------------- callbacks
    def on_points(self, msg: PointCloud2) -> None:
        self.diag.inc("received")
        if not self._current("points", "/camera/points", stamp_to_ns(msg.header.stamp)):
            return
        if msg.header.frame_id != self.p.world_frame:
            self.diag.inc("rejected")
            self.warn.warn("frame", f"/camera/points frame_id '{msg.header.frame_id}' != world_frame "
                                    f"'{self.p.world_frame}' (no tf2 here): view ignored")
            return
        try:
            pts = pointcloud2_to_xyz(msg)
        except ValueError as e:
            self.diag.inc("rejected")
            self.warn.warn("fields", f"/camera/points unusable: {e}")
            return
        if pts.shape[0] == 0:
            self.diag.inc("rejected")
            self.warn.warn("empty", "/camera/points: empty cloud ignored")
            return
        stamp = stamp_to_ns(msg.header.stamp)
        # stamped an episode's length after the fitted views: a later recording (stamps jumped forward)
        far_ahead = self.last_view_stamp is not None and stamp - self.last_view_stamp > EPISODE_SPAN_NS
        if self.fitted and (self.interaction_over or far_ahead or not self.episode_active
                            and self.last_view_wall is not None
                            and time.monotonic() - self.last_view_wall >= float(self.p.quiet_time_s)):
            # a new exploration: the next episode's lead-in, or views after a pause with no
            # interaction in between
            self.views.clear()
            self.fitted = False
            self.interaction_over = False
        if self.fitted:
            self.diag.inc("dropped")
            self.warn.warn("late", "/camera/points view after this exploration was fitted: ignored (counted as dropped)")
            return
        self.views.append(pts)
        if len(self.views) > self.p.max_views:
            self.views.pop(0)
        self.last_view_ns = now_ns(self)
        self.last_view_wall = time.monotonic()
        self.last_stamp_ns = max(self.last_stamp_ns, stamp)
        self.last_view_stamp = stamp
        n = int(self.p.exploration_views)
        if n and len(self.views) >= n:
            self.do_fit("exploration complete")

    def on_action(self, msg: InteractionAction) -> None:
        if not self._current("action", self.p.action_topic, stamp_to_ns(msg.header.stamp)):
            return
        if msg.phase != InteractionAction.IDLE:
            if not self.episode_active:
                self.episode_active = True
                if not self.views and not self.fitted:
                    self.diag.inc("missed_explorations")
                    self.warn.warn("missed", f"episode under way (phase {msg.phase}) with no exploration view "
                                             f"received: its exploration was missed, no superquadric for it")
                # Topics arrive out of step with each other (max-rate replay): views published
                # just before the onset may still be in flight, so fit a moment later.
                self.onset_wall = time.monotonic()
        else:
            if self.episode_active and self.fitted:
                self.interaction_over = True
            self.episode_active = False
            self.onset_wall = None

    def on_timer(self) -> None:
        if self.fitted or not self.views or self.last_view_ns is None:
            return
        if self.onset_wall is not None and time.monotonic() - max(self.onset_wall, self.last_view_wall) >= \
                float(self.p.onset_settle_s):
            self.do_fit("palpation onset")
            return
        # wall time: with a replayed /clock at max rate, sim time races ahead of delivery
        if time.monotonic() - self.last_view_wall >= float(self.p.quiet_time_s):
            self.do_fit("quiet time")

    # ----------------------------------------------------------------- fit
    def do_fit(self, reason: str) -> None:
        pts = np.concatenate(self.views, axis=0)
        self.fitted = True
        if pts.shape[0] < self.p.min_points:
            self.diag.inc("fit_failures")
            self.warn.warn("few", f"only {pts.shape[0]} points from {len(self.views)} views (< min_points "
                                  f"{self.p.min_points}): no fit")
            return
        t = time.perf_counter()
        try:
            # the same call the dataset builder makes (core.visual_observer)
            fit = fit_exploration_clouds(self.views, table_z=float(self.p.table_z), seed=int(self.p.seed),
                                         max_points=int(self.p.max_points))
        except Exception as e:  # noqa: BLE001 - keep running, report
            self.diag.inc("fit_failures")
            self.diag.set_error(f"fit failed: {e}")
            self.warn.error("fitfail", f"superquadric fit failed: {e}")
            return
        ms = (time.perf_counter() - t) * 1e3
        expected = int(self.p.exploration_views)
        if expected and len(self.views) < expected:
            self.diag.inc("missed_views", expected - len(self.views))
            self.warn.warn("fewviews", f"superquadric from {len(self.views)} of the {expected} exploration views "
                                       f"({reason}): {expected - len(self.views)} missed")
        self.fit = fit
        self.diag.set_error(None)
        self.diag.inc("fits")
        self.diag.set_value("fit_ms", ms)
        self.diag.set_value("fit_rmse_m", fit.rmse)
        self.diag.set_value("shape_class", fit.shape_class)
        self.diag.set_value("height_m", fit.height)
        stamp = self.last_stamp_ns
        frame = self.p.world_frame
        self.pub_sq.publish(fit_to_msg(fit, stamp, frame))
        self.pub_pose.publish(matrix_to_pose_stamped(fit.T_world_obj, stamp, frame))
        self.pub_marker.publish(fit_to_marker(fit, stamp, frame, self.p.marker_alpha))
        self.get_logger().info(
            f"superquadric ({reason}, {len(self.views)} views, {pts.shape[0]} pts, {ms:.1f} ms): {fit.shape_class} "
            f"a=({fit.scale[0]:.4f}, {fit.scale[1]:.4f}, {fit.scale[2]:.4f}) m eps=({fit.epsilon[0]:.2f}, "
            f"{fit.epsilon[1]:.2f}) rmse={fit.rmse * 1e3:.2f} mm")


def main(args=None):
    return run_node(SuperquadricNode, args, executor="events")


if __name__ == "__main__":
    raise SystemExit(main())
