"""Plans to velocity commands for a robot, with the obstacle memory's guard (beyond the
paper): the local controller that ``simulate`` drives its simulated robot with and the
ROS 2 node commands a real one with.

* **State** ``(x, y, yaw)``: the odometry frame (z up), metres and radians, ``yaw``
  counter-clockwise from +x. The robot frame is REP 103 (x forward, y left) with its
  origin on the ground under the camera, as ``Plan.path_m``.
* **Unicycle**: ``x' = v cos yaw``, ``y' = v sin yaw``, ``yaw' = w``, integrated exactly
  (a straight segment, or an arc of radius ``v / w``) by :func:`arc`. The speed limit
  ``|v| <= max_speed_mps``, ``|w| <= max_yaw_rate`` (:meth:`Robot.limit`) scales a
  command that turns too fast down as a whole, so the robot stays on the arc it chose.
* **Plan to command** (:class:`Driver`): a ``reached`` plan is followed by pure pursuit
  on its first steps: the look-ahead point is the first ``path_m`` point at least
  ``lookahead_m`` from the robot (else the last one), forward speed the limit, yaw rate
  ``v * 2 y / (x^2 + y^2)`` (the arc through the robot and that point). A plan that is
  not reached carries the paper's recovery, ``rotate_deg`` (15 deg): the robot turns on
  the spot by that much within the step, keeping the direction of a recovery's first
  turn until a plan is followed again (and never past 90 deg from the goal's direction);
  but by default a ``blocked`` or ``oscillating``
  plan whose free steps reach ``follow_m`` ahead is followed at half speed (the robot
  executes only its first steps). ``stop`` (a frame that could not be segmented) stands
  still. The ROS node's Twist rule (:func:`smallobstacle.ros2.messages.twist_command`)
  is the same pure pursuit (:func:`pursuit_command`, one implementation).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from smallobstacle.frame import InputError
from smallobstacle.geometry.ground import GroundModel
from smallobstacle.planning.apf import Plan, metric_path
from smallobstacle.planning.costmap import cost_to_go
from smallobstacle.planning.memory import (
    ObstacleMemory,
    footprint_hits,
    in_footprint,
    odometry_frame,
    robot_frame,
)

SWEEP_STEP_M = 0.01                 # collision samples along a motion: at most 1 cm ...
SWEEP_STEP_RAD = math.radians(1.0)  # ... and 1 deg apart
GUARD_HORIZON_S = 0.5               # the memory guard checks a command this far past the step
GUARD_MARGIN_M = 0.03               # ... with the footprint grown by this on every side
GUARD_REVERSE_MPS = 0.15            # ... and backs up this fast when no turn is safe
DETOUR_RELEASE_S = 1.0              # a detour ends when the plan is clear for this much longer
GUARD_ARC_STEP = 0.15               # the detour's candidate yaw rates this far apart (rad/s)
DETOUR_SPEEDS = (0.5, 0.25, 0.0)    # ... and forward speeds (fractions of the limit)
DETOUR_EXTENT_M = 2.0               # the detour's grid reaches this far ahead and to the sides
DETOUR_SPIN_COST = 0.2              # ... and a turn on the spot against its last costs this (m)
SPIN_DETOUR_TURNS = 8               # this many recovery turns in a row: a detour to the goal
STUCK_S = 5.0                       # a robot that has moved less than STUCK_M in this long ...
STUCK_M = 0.15                      # ... is guarded without the margin (wedged: Driver.guard)
LOOK_AHEAD_M = 0.5                  # a wedged robot blocked by unseen points this far ahead ...
LOOK_BACK_M = 1.5                   # ... backs up at most this far to look at them
PARTIAL_RULES = ("follow", "turn")
CONTROL_HZ = 4.0                    # the robot plans and commands this often (Hz) ...
LOOKAHEAD_MARGIN_M = 0.5            # ... pure pursuit looks this far past the nearest ground
MEMORY_KEEP_M = 2.0                 # ... and the memory holds obstacle points this close


@dataclass(frozen=True)
class Robot:
    """The simulated robot: footprint box (metres), speed limit (m/s, rad/s).

    The footprint is centred on the robot's origin (under the camera); its width is the
    planner's ``robot_width_m`` (0.5 m by default)."""

    length_m: float = 0.5
    width_m: float = 0.5
    height_m: float = 1.3
    clearance_m: float = 0.005
    max_speed_mps: float = 0.5
    max_yaw_rate: float = 1.2

    def __post_init__(self) -> None:
        for name in ("length_m", "width_m", "height_m", "max_speed_mps", "max_yaw_rate"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise InputError(f"robot: {name} must be positive, got {getattr(self, name)}")
        if not 0 <= self.clearance_m < self.height_m:
            raise InputError(f"robot: need 0 <= clearance_m < height_m, got "
                             f"{self.clearance_m}, {self.height_m}")

    def limit(self, v: float, w: float) -> tuple[float, float]:
        """``(v, w)`` within the speed limit: ``v`` clipped to ``[-max, max]``; a yaw rate
        above the limit scales both down, keeping the arc (a turn on the spot is clipped)."""
        v = float(np.clip(v, -self.max_speed_mps, self.max_speed_mps))
        return keep_arc(v, w, self.max_yaw_rate)


def keep_arc(v: float, w: float, max_yaw_rate: float) -> tuple[float, float]:
    """``(v, w)`` with ``|w| <= max_yaw_rate``: a faster turn scales ``v`` and ``w`` down
    together, so the robot stays on the arc of radius ``v / w`` (a turn on the spot is
    clipped)."""
    if abs(w) > max_yaw_rate:
        scale = max_yaw_rate / abs(w)
        v, w = (v * scale if v else 0.0), math.copysign(max_yaw_rate, w)
    return v, float(w)


def arc(state, v: float, w: float, times) -> np.ndarray:
    """Unicycle states ``(N, 3)`` float64 ``(x, y, yaw)`` after ``times`` ``(N,)`` seconds
    of the command ``(v m/s, w rad/s)`` from ``state`` (exact; negative times go back)."""
    x, y, yaw = (float(s) for s in state)
    t = np.atleast_1d(np.asarray(times, np.float64))
    heading = yaw + w * t
    if abs(w) < 1e-9:
        xs, ys = x + v * t * math.cos(yaw), y + v * t * math.sin(yaw)
    else:
        xs = x + v / w * (np.sin(heading) - math.sin(yaw))
        ys = y - v / w * (np.cos(heading) - math.cos(yaw))
    return np.column_stack([xs, ys, heading])


def pursuit_command(xy: np.ndarray, lookahead_m: float, speed_mps: float,
                    max_yaw_rate: float) -> tuple[float, float]:
    """``(v, w)`` of pure pursuit on the metric path ``xy`` ``(N, 2)`` (robot frame,
    metres): the arc through the robot and the look-ahead point, the first point at
    least ``lookahead_m`` away (else the last one), at ``speed_mps``, slowed on the same
    arc where it turns faster than ``max_yaw_rate`` (:func:`keep_arc`); standing still
    with fewer than two points. The one rule of :class:`Driver` and the ROS node's Twist
    (:func:`smallobstacle.ros2.messages.twist_command`)."""
    if len(xy) < 2:
        return 0.0, 0.0
    reach = np.hypot(xy[:, 0], xy[:, 1])
    ahead = np.nonzero(reach >= lookahead_m)[0]
    x, y = xy[ahead[0]] if len(ahead) else xy[-1]
    v = float(speed_mps)
    return keep_arc(v, v * 2.0 * y / max(x * x + y * y, 1e-9), max_yaw_rate)


def pure_pursuit(plan: Plan, robot: Robot, lookahead_m: float) -> tuple[float, float]:
    """``(v, w)`` following a ``reached`` plan's metric path at the robot's speed limit
    (:func:`pursuit_command`; module docstring); standing still when it has no metric
    path or ends where the robot stands."""
    return pursuit_command(metric_path(plan), lookahead_m, robot.max_speed_mps,
                           robot.max_yaw_rate)


class Driver:
    """Plans to commands, one control step of ``dt`` seconds at a time.

    ``command(plan)``: standing still on ``stop``; pure pursuit on a ``reached`` plan;
    the recovery turn of ``plan.rotate_deg`` within the step on any other plan, except
    that with ``partial="follow"`` (the default) a ``blocked`` or ``oscillating`` plan
    whose free steps reach at least ``follow_m`` ahead is followed at half speed: the
    robot executes only the first steps before it plans again, and with the ``reachable``
    destination the APF mostly stalls far ahead, in the clutter near the horizon, after a
    long free stretch. ``partial="turn"`` is the paper's rule literally (turn whenever
    the plan is not reached). A recovery keeps the direction of its first turn until a
    plan is followed again (ours: the planner picks the side with more road afresh on
    every frame, and after a turn to the left the right side often holds more, so a
    robot obeying each frame swings back and forth forever), and, given the robot's
    ``heading`` from the goal's direction, turns back the other way rather than past
    ``heading_limit_deg`` from it (ours: a robot that knows where its goal lies does not
    turn round and drive back; None: no limit)."""

    def __init__(self, robot: Robot, dt: float, lookahead_m: float,
                 follow_m: float | None = None, partial: str = "follow",
                 heading_limit_deg: float | None = 90.0, rotate_deg: float = 15.0) -> None:
        follow_m = lookahead_m + 1.0 if follow_m is None else follow_m
        if not (dt > 0 and lookahead_m >= 0 and follow_m >= 0):
            raise InputError(f"driver: need dt > 0, lookahead_m >= 0 and follow_m >= 0, got "
                             f"{dt}, {lookahead_m}, {follow_m}")
        if partial not in PARTIAL_RULES:
            raise InputError(f"driver: partial-plan rule {partial!r}: expected "
                             f"{' or '.join(PARTIAL_RULES)}")
        self.robot, self.dt = robot, float(dt)
        self.lookahead_m, self.follow_m, self.partial = float(lookahead_m), float(follow_m), partial
        self.heading_limit_deg, self.rotate_deg = heading_limit_deg, float(rotate_deg)
        self.reset()

    def reset(self) -> None:
        """Forget a recovery or a detour in progress (a new episode)."""
        self.turn_deg = 0.0
        self.detour_goal: tuple[float, float] | None = None  # odometry frame, metres
        self.detour_spin = 0.0  # the sign of the detour's last motion if a turn on the spot
        self.heading: float | None = None  # the last command's heading from the goal, rad
        self.spins = 0  # recovery turns on the spot since a plan was last followed
        # (t, x, y) of the guarded steps of the last STUCK_S seconds (odometry frame)
        self.recent: deque[tuple[float, float, float]] = deque()
        self.guard_steps = 0  # guarded steps so far: their time when none is given
        # a back-up to look under way: where it began (x, y) and the points it looks for
        self.look_back: tuple[float, float, np.ndarray] | None = None

    def command(self, plan: Plan, heading: float | None = None) -> tuple[float, float]:
        """``(v m/s, w rad/s, positive = left)`` executing ``plan`` for one step;
        ``heading``: the robot's yaw from the goal's direction (radians), if known."""
        self.heading = heading
        if plan.status == "stop":
            return 0.0, 0.0
        if plan.status == "reached":
            self.turn_deg, self.spins = 0.0, 0
            return pure_pursuit(plan, self.robot, self.lookahead_m)
        if self.partial == "follow":
            xy = metric_path(plan)
            if len(xy) >= 2 and float(np.hypot(xy[:, 0], xy[:, 1]).max()) >= self.follow_m:
                v, w = pure_pursuit(plan, self.robot, self.lookahead_m)
                self.turn_deg, self.spins = 0.0, 0
                return self.robot.limit(v / 2, w / 2)
        if self.turn_deg == 0.0:
            self.turn_deg = float(plan.rotate_deg)
        if heading is not None and self.heading_limit_deg is not None:
            after = math.degrees(math.remainder(heading, 2 * math.pi)) + self.turn_deg
            if abs(after) > self.heading_limit_deg and after * self.turn_deg > 0:
                self.turn_deg = -self.turn_deg  # back towards the goal's side
        self.spins += 1
        return self.robot.limit(0.0, math.radians(self.turn_deg) / self.dt)

    def guard(self, v: float, w: float, state, memory: ObstacleMemory,
              plan: Plan | None = None, t: float | None = None) -> tuple[float, float]:
        """``(v, w)`` if its motion over the step and :data:`GUARD_HORIZON_S` more keeps
        the footprint (grown by :data:`GUARD_MARGIN_M`) off every obstacle point in
        ``memory`` (those it already covers aside: no motion avoids them); else:

        1. a **detour**, for a forward command towards its path's point
           :data:`DETOUR_EXTENT_M` ahead (:meth:`_plan_point`; unless the memory holds
           an obstacle point within the robot's half width and the margin of it: the
           segmenter called road a drop or a patch the depth shows raised, so it is
           closed off), else
           towards the point that far in the goal's direction (:meth:`_goal_point`),
           for a recovery turn (towards that point: a robot between an obstacle and a
           wall, every view blocked, otherwise turns back and forth on the spot), or
           while a detour is under way
           (then also instead of a recovery turn): of the
           candidate motions (:data:`DETOUR_SPEEDS` x yaw rates :data:`GUARD_ARC_STEP`
           apart up to the limit, but not standing still, and backing up at
           :data:`GUARD_REVERSE_MPS`) whose
           footprint stays clear over the same horizon, the one ending where the
           cost-to-go (:func:`smallobstacle.planning.costmap.cost_to_go`, round the
           remembered points to the path's point nearest :data:`DETOUR_EXTENT_M` ahead)
           is least, at its end and 0.25 m ahead of it along its heading (the image
           cannot show an obstacle the robot is passing, so its plan heads straight
           through it; this is the dynamic-window approach of a robot's local
           planner); no motion that ends facing farther than ``heading_limit_deg``
           from the goal's direction (the last command's ``heading``) unless it turns
           back towards it, and a turn on the spot against the detour's last one
           charged :data:`DETOUR_SPIN_COST` (two nearly equal turns otherwise alternate
           for ever). The goal is kept, in the odometry frame, until the robot is
           within 0.3 m of it or a forward command is clear again, over the horizon
           and :data:`DETOUR_RELEASE_S` more, and its path's point is not closed off
           (released at the guard's own horizon, a detour that backs off a gap the plan
           heads into ends one step later, the plan drives back in, and the two
           alternate until the time-out: the oracle, outdoor seed 23);
        2. otherwise a recovery turn on the spot (the recovery's direction, or away
           from the side that holds more of the points just ahead), the other turn,
           backing up, standing still.

        A recovery turn that is clear becomes a detour towards the goal's direction too
        once :data:`SPIN_DETOUR_TURNS` turns have followed each other without a plan to
        follow (a robot the image planner finds blocked in every view otherwise only
        turns; the memory's volumes keep that detour out of a box's unseen side).

        A robot **wedged** in, that has moved less than :data:`STUCK_M` over the last
        :data:`STUCK_S` seconds of guarded steps (:meth:`_wedged`; ``t``: this step's time,
        seconds, None: the guarded steps so far times ``dt``, as ``simulate`` steps exactly
        ``dt``), is guarded without the margin (the footprint
        itself, the cost-to-go's radius its half width) until it moves on: beside a kerb
        that closes in ahead, within the margin of it, every turn and every forward arc
        sweeps a corner into the margin, and the detour creeps forward and backs up in
        turn until the time-out (outdoor seed 20, ``ours``). Every time-out of the
        closed-loop runs ``sim-v5`` and ``sim-v6`` (the range baseline's outdoors aside)
        had such a stretch, and 3 of the 683 episodes of ``sim-v5`` that reached their goal.

        A wedged robot that no forward motion can move, held by remembered points
        within :data:`LOOK_AHEAD_M` ahead of its front that the camera does not see from
        where it stands (below the image's bottom row: a point remembered from afar, a
        false detection as often as a real one, is never seen again from there, and the
        robot turned on the spot until the time-out: shift world seed 13, a phantom 0.4 m
        ahead of a 0.5 m camera), first **backs up to look**
        (:meth:`_look_back`): straight back at :data:`GUARD_REVERSE_MPS`, while that is
        clear, until those points are in view or forgotten, or :data:`LOOK_BACK_M` on
        (a robotics stack's back-up recovery, with a reason to stop). In view, the next
        frame shows them again or as road, and the memory keeps or forgets them.

        A ``stop`` plan (a frame that could not be segmented) stands still, detour or not."""
        wedged = self._wedged(state, t)
        if plan is not None and plan.status == "stop":
            return 0.0, 0.0  # a frame that could not be segmented: stand still, whatever
        margin = 0.0 if wedged else GUARD_MARGIN_M
        horizon = self.dt + GUARD_HORIZON_S
        look = self._look_back(state, memory, wedged, horizon)
        if look is not None:
            return look
        held = self._held_goal(state)
        # a detour under way ends only when the plan is clear for DETOUR_RELEASE_S more
        release = horizon if held is None else horizon + DETOUR_RELEASE_S
        clear = self._clear_test(state, memory, margin, release)
        ahead = self._plan_point(v, plan)
        closed = ahead is not None and len(memory.near(
            odometry_frame(ahead, state)[0], self.robot.width_m / 2 + margin)) > 0
        spinning = v == 0 and w != 0 and self.spins >= SPIN_DETOUR_TURNS and held is None
        if clear(v, w, release) and (held is None or (v > 0 and not closed)) and not spinning:
            self.detour_goal, self.detour_spin = None, 0.0
            return v, w
        # the segmenter called road what the memory holds there: towards the goal instead
        goals = [held] if held is not None else [None if closed else ahead,
                                                 self._goal_point(v, w)]
        detour = self._detour_to_first(goals, state, memory, w, clear, horizon, margin)
        if detour is not None:
            return detour
        self.detour_goal, self.detour_spin = None, 0.0
        return self._recover(state, memory, clear)

    def _detour_to_first(self, goals, state, memory: ObstacleMemory, w: float, clear,
                         horizon: float, margin: float) -> tuple[float, float] | None:
        """:meth:`guard`'s step 1: the detour towards the first of ``goals`` (robot-frame
        points, None skipped) that has one (:meth:`_detour`), which becomes the detour
        under way; None when none has."""
        for goal in (g for g in goals if g is not None):
            best = self._detour(state, memory, goal, w, clear, horizon, margin)
            if best is not None:
                self.detour_goal = tuple(float(a) for a in odometry_frame(goal, state)[0])
                return best
        return None

    def _rates(self) -> np.ndarray:
        """The detour's candidate yaw rates (rad/s): :data:`GUARD_ARC_STEP` apart up to
        the robot's limit."""
        n = int(round(self.robot.max_yaw_rate / GUARD_ARC_STEP))
        return np.linspace(-self.robot.max_yaw_rate, self.robot.max_yaw_rate, 2 * n + 1)

    def _look_back(self, state, memory: ObstacleMemory, wedged: bool,
                   horizon: float) -> tuple[float, float] | None:
        """:meth:`guard`'s back-up to look: the command ``(v, w)`` while one is under way
        or begins (``wedged``, no forward candidate of the detour clear over ``horizon``
        without the margin, and stored points within :data:`LOOK_AHEAD_M` ahead of the
        footprint's front, inside its width, out of the camera's view); None otherwise,
        and once those points are all in view or forgotten, the robot has backed up
        :data:`LOOK_BACK_M`, or backing up is not clear."""
        if self.look_back is None and not wedged:
            return None
        clear = self._clear_test(state, memory, 0.0, horizon)
        if self.look_back is None:
            r = self.robot
            if any(clear(s * r.max_speed_mps, float(q), horizon)
                   for s in DETOUR_SPEEDS if s > 0 for q in self._rates()):
                return None
            along, across = (a[0] for a in robot_frame(memory.points, state))
            ahead = ((along > r.length_m / 2) & (along <= r.length_m / 2 + LOOK_AHEAD_M)
                     & (np.abs(across) <= r.width_m / 2))
            unseen = memory.points[ahead & ~memory.in_view(memory.points, state)]
            if not len(unseen):
                return None
            self.look_back = (float(state[0]), float(state[1]), unseen)
        x0, y0, points = self.look_back
        stored = points[np.isin(points @ [1, 1j], memory.points @ [1, 1j])]
        if (not (~memory.in_view(stored, state)).any()
                or math.dist((x0, y0), (float(state[0]), float(state[1]))) >= LOOK_BACK_M
                or not clear(-GUARD_REVERSE_MPS, 0.0, self.dt)):
            self.look_back = None
            return None
        self.detour_goal, self.detour_spin, self.turn_deg = None, 0.0, 0.0
        return -GUARD_REVERSE_MPS, 0.0

    def _wedged(self, state, t: float | None) -> bool:
        """Record this guarded step at ``state``, time ``t`` (seconds; None: the guarded
        steps so far times ``dt``), and whether the robot is wedged (:meth:`guard`): it has
        been guarded for :data:`STUCK_S` seconds, this step's ``dt`` included (the steps
        from ``t - (STUCK_S - dt)`` to ``t``), and lies less than :data:`STUCK_M` from
        where it was at the first of them (the last step at or before that time). A time
        earlier than the last step's starts the history again."""
        t = self.guard_steps * self.dt if t is None else float(t)
        self.guard_steps += 1
        if self.recent and t < self.recent[-1][0]:
            self.recent.clear()
        self.recent.append((t, float(state[0]), float(state[1])))
        start = t - (STUCK_S - self.dt) + 1e-9  # (exact steps: 1e-9 s for rounding)
        while len(self.recent) >= 2 and self.recent[1][0] <= start:
            self.recent.popleft()  # keep the last step at or before the start, no older
        t0, x0, y0 = self.recent[0]
        return t0 <= start and math.dist((x0, y0), (float(state[0]), float(state[1]))) < STUCK_M

    def _clear_test(self, state, memory: ObstacleMemory, margin: float, release: float):
        """``clear(v, w, seconds)``: whether the motion ``(v, w)`` from ``state`` keeps the
        footprint grown by ``margin`` off the memory's obstacle points for ``seconds``
        (those it covers at ``state`` aside: no motion avoids them, the truth decides
        those); the points are those a motion of up to ``release`` seconds can reach."""
        r = self.robot
        size = (r.length_m, r.width_m, margin)
        reach = (r.max_speed_mps * release
                 + math.hypot(r.length_m / 2, r.width_m / 2) + margin)
        points = memory.near(state, reach + 0.05)
        points = points[~in_footprint(points, state, *size)[0]]

        def clear(v_: float, w_: float, seconds: float) -> bool:
            states = arc(state, v_, w_, sweep_times(v_, w_, seconds))
            return not footprint_hits(points, states, *size)

        return clear

    def _recover(self, state, memory: ObstacleMemory, clear) -> tuple[float, float]:
        """:meth:`guard`'s step 2: a recovery turn on the spot that is ``clear`` over the
        step (the recovery's direction, or :meth:`_turn_away`), the other turn, backing
        up at :data:`GUARD_REVERSE_MPS`, else standing still."""
        turn = self.turn_deg
        if turn == 0.0:
            turn = self._turn_away(state, memory)
        for deg in (turn, -turn):
            w_turn = math.radians(deg) / self.dt
            if clear(0.0, w_turn, self.dt):
                self.turn_deg = deg
                return self.robot.limit(0.0, w_turn)
        if clear(-GUARD_REVERSE_MPS, 0.0, self.dt):
            return -GUARD_REVERSE_MPS, 0.0
        return 0.0, 0.0

    def _detour(self, state, memory: ObstacleMemory, goal: np.ndarray, w: float, clear,
                horizon: float, margin: float = GUARD_MARGIN_M) -> tuple[float, float] | None:
        """The detour's command (:meth:`guard`, step 1), or None when no candidate is
        clear or none leads anywhere; the cost-to-go keeps the half width and ``margin``
        from the remembered points where it can."""
        r = self.robot
        points, flat = (np.column_stack([a[0] for a in robot_frame(
            memory.near(state, 1.5 * DETOUR_EXTENT_M, flat=f), state)]) for f in (False, True))
        field = cost_to_go(points, goal, r.width_m / 2 + margin, DETOUR_EXTENT_M,
                           flat=flat)
        candidates = [(s * r.max_speed_mps, float(q)) for s in DETOUR_SPEEDS
                      for q in self._rates() if s or q]  # standing still leads nowhere
        candidates.append((-GUARD_REVERSE_MPS, 0.0))
        ends = np.array([arc((0.0, 0.0, 0.0), v_, w_, [horizon])[0] for v_, w_ in candidates])
        ahead = ends[:, :2] + 0.25 * np.column_stack([np.cos(ends[:, 2]), np.sin(ends[:, 2])])
        score = field.at(ends[:, :2]) + field.at(ahead)
        if self.heading is not None and self.heading_limit_deg is not None:
            now = abs(math.remainder(self.heading, 2 * math.pi))
            after = np.abs(np.remainder(self.heading + ends[:, 2] + math.pi, 2 * math.pi)
                           - math.pi)
            limit = math.radians(self.heading_limit_deg)
            score[(after > limit) & (after >= now)] = np.inf  # not away from the goal
        speeds, yaw_rates = np.array(candidates).T
        score += 0.01 * np.abs(yaw_rates - w)  # ties: nearest w
        score[(speeds == 0) & (yaw_rates * self.detour_spin < 0)] += DETOUR_SPIN_COST
        for k in np.argsort(score, kind="stable"):
            if not np.isfinite(score[k]):
                return None
            if clear(*candidates[k], horizon):
                v_, w_ = candidates[k]
                self.detour_spin = float(np.sign(w_)) if v_ == 0 else 0.0
                return self.robot.limit(v_, w_)
        return None

    def _held_goal(self, state) -> np.ndarray | None:
        """The goal of the detour under way in the robot frame at ``state``, until the
        robot is within 0.3 m of it; None when there is none (or no more)."""
        if self.detour_goal is None:
            return None
        goal = np.array([a[0, 0] for a in robot_frame(np.array([self.detour_goal]), state)])
        if math.hypot(*goal) > 0.3:
            return goal
        self.detour_goal = None
        return None

    def _plan_point(self, v: float, plan: Plan | None) -> np.ndarray | None:
        """For a forward command, the point of ``plan``'s metric path nearest
        :data:`DETOUR_EXTENT_M` ahead (robot frame); None otherwise."""
        xy = metric_path(plan) if (v > 0 and plan is not None) else np.zeros((0, 2))
        if not len(xy):
            return None
        return xy[np.argmin(np.abs(np.hypot(xy[:, 0], xy[:, 1]) - DETOUR_EXTENT_M))]

    def _goal_point(self, v: float, w: float) -> np.ndarray | None:
        """For a forward command or a recovery turn on the spot, the point
        :data:`DETOUR_EXTENT_M` ahead in the goal's direction (the last command's
        ``heading``; robot frame); None otherwise."""
        if (v > 0 or w != 0) and self.heading is not None:
            return DETOUR_EXTENT_M * np.array([math.cos(self.heading), -math.sin(self.heading)])
        return None

    def _turn_away(self, state, memory: ObstacleMemory) -> float:
        """``rotate_deg`` towards the side with fewer of the points up to 1 m ahead."""
        along, across = (a[0] for a in robot_frame(memory.points, state))
        ahead = (along > 0) & (along < self.robot.length_m / 2 + 1.0)
        left = int((across[ahead] > 0).sum())
        right = int(ahead.sum()) - left
        return -self.rotate_deg if left > right else self.rotate_deg


def sweep_times(v: float, w: float, dt: float) -> np.ndarray:
    """Sample times ``(N,)`` in ``(0, dt]`` at most 1 cm and 1 deg of motion apart."""
    n = max(1, math.ceil(max(abs(v) * dt / SWEEP_STEP_M, abs(w) * dt / SWEEP_STEP_RAD)))
    return np.linspace(dt / n, dt, n)


def nearest_ground_m(ground: GroundModel, width: int, height: int) -> float:
    """How far ahead (m) the camera first sees the ground: the bottom row's centre."""
    return float(ground.pixel_to_ground(height - 1, width // 2)[0])


def camera_driver(ground: GroundModel, width: int, height: int, robot: Robot | None = None,
                  dt: float = 1.0 / CONTROL_HZ, lookahead_margin_m: float = LOOKAHEAD_MARGIN_M,
                  **kwargs) -> Driver:
    """The :class:`Driver` of a robot whose camera (``ground``, a ``width`` x ``height``
    image) first sees the ground :func:`nearest_ground_m` ahead: pure pursuit looks
    ``lookahead_margin_m`` past that, one step lasts ``dt`` seconds; ``kwargs`` go to
    :class:`Driver` (``partial``, ``heading_limit_deg``, ``rotate_deg``). ``simulate``
    and ``run`` on a recording with odometry build their drivers with it."""
    lookahead = nearest_ground_m(ground, width, height) + lookahead_margin_m
    return Driver(robot or Robot(), dt, lookahead, **kwargs)


class GuardedDriver:
    """A :class:`Driver` and the obstacle memory it is guarded by, over a stream of
    frames: what ``simulate`` drives its robot with and ``run`` / the ROS 2 node command
    a real one with (one rule in one place).

    Each :meth:`command`: the driver's command for the plan; with a ``pose`` (odometry
    frame) the frame's road and depth go into the memory
    (:class:`~smallobstacle.planning.memory.ObstacleMemory`, made from the first frame
    with a ``ground`` model, its ground replaced by each later frame's) and
    :meth:`Driver.guard` checks the command against it; without a pose, or before any
    frame had a ground model, the plan's command alone. ``guarded`` counts the commands
    the guard changed, ``unposed`` those given without a pose."""

    def __init__(self, driver: Driver, keep_m: float = MEMORY_KEEP_M,
                 memory: bool = True) -> None:
        self.driver, self.keep_m, self.use_memory = driver, float(keep_m), bool(memory)
        self.memory: ObstacleMemory | None = None
        self.guarded = self.unposed = 0

    def reset(self) -> None:
        """A new stream or episode: forget the memory and any recovery under way."""
        self.driver.reset()
        if self.memory is not None:
            self.memory.reset()

    def command(self, plan: Plan, pose=None, road: np.ndarray | None = None,
                depth: np.ndarray | None = None, ground: GroundModel | None = None,
                t: float | None = None, heading: float | None = None
                ) -> tuple[float, float]:
        """``(v m/s, w rad/s)`` for ``plan`` at ``pose`` ``(x, y, yaw)`` (None: unknown);
        ``road`` ``(H, W)`` the segmenter's binary road before the morphology and
        ``depth`` ``(H, W)`` metres of the same frame (None when it could not be
        segmented), ``t`` its time (s; the memory's clock and the guard's, whose wedged
        test counts seconds; None: the memory's 0 and the guard's steps times ``dt``),
        ``heading`` the robot's yaw from the goal's direction (rad, if known)."""
        v, w = self.driver.command(plan, heading=heading)
        self.unposed += pose is None
        if pose is None or not self.use_memory:
            return v, w
        if ground is not None and road is not None:
            if self.memory is None:
                self.memory = ObstacleMemory(ground, keep_m=self.keep_m,
                                             max_height_m=self.driver.robot.height_m)
            self.memory.set_ground(ground)
            self.memory.update(road, pose, 0.0 if t is None else t, depth)
        if self.memory is None:
            return v, w
        safe = self.driver.guard(v, w, pose, self.memory, plan, t)
        self.guarded += safe != (v, w)
        return safe
