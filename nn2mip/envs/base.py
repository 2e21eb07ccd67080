"""The common task interface and the pymunk push simulator shared by pushing, sorting and rope.

:class:`TaskEnv` is a ``gymnasium.Env`` with what data collection, training and control
need besides the gymnasium API: flat float observations and actions, their dimensions and
bounds, the discrete action values (or ``None``), ``sample_action(rng)`` for random
interaction, ``sample_goal(rng)`` and ``metrics(obs, goal)``.

:class:`PushEnv` is the pymunk part. One action is a straight push ``(x0, y0, x1, y1)``
in workspace units (a square ``[0, workspace]^2``, 500 by default): the circular pusher is
lifted and put down at the start point, moves at constant speed to the end point, and
stops there; the objects are then simulated until they come to rest (capped). Planar
friction to the ground is emulated the way pymunk's tank demo does: a pivot joint (linear)
and a gear joint (angular) from each body to the static body, with ``max_bias = 0`` and
``max_force`` equal to the friction force/torque.

**Start points inside an object.** A pusher cannot be put down inside an object, so a
start point that lies inside an object (or closer to it than the pusher radius) is moved
to the nearest free point: the point is pushed out along the shape's outward normal
until the pusher disc touches nothing. ``info["start"]`` is the start actually used and
``info["start_adjusted"]`` says whether it moved. The end point is kept as given.

**Bad actions.** A NaN/inf or a wrongly shaped action raises ``ValueError``; so does an
action outside the action box by more than a tolerance (1e-6 of the box size), while
smaller overshoots (solver round-off) are clipped.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pymunk

__all__ = ["TaskEnv", "PushEnv", "Canvas"]


class TaskEnv(gym.Env):
    """Base class of nn2mip tasks (gymnasium API plus what nn2mip's tools need).

    Attributes set by subclasses: ``name``, ``obs_dim``, ``action_dim``, ``action_low``,
    ``action_high`` (float arrays), ``discrete_actions`` (list of allowed values of a
    one-dimensional action, or ``None`` for continuous actions).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}
    name: str = "task"
    discrete_actions: list[float] | None = None
    #: relative tolerance for actions slightly outside the box (clipped rather than refused)
    action_tolerance: float = 1e-6

    def __init__(self, render_mode: str | None = "rgb_array"):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r} is not supported; nn2mip tasks render "
                             "'rgb_array' images only (no window)")
        self.render_mode = render_mode
        self.goal: np.ndarray | None = None

    # -- what subclasses provide -------------------------------------------------------------
    def sample_action(self, rng: np.random.Generator) -> np.ndarray:
        """A random action for data collection (for pushes: one that mostly touches an object)."""
        raise NotImplementedError

    def sample_goal(self, rng: np.random.Generator) -> np.ndarray:
        """A random goal, shaped like an observation."""
        raise NotImplementedError

    def metrics(self, obs, goal) -> dict:
        """Task metrics of observation(s) ``obs`` against ``goal``; always has ``"success"``."""
        raise NotImplementedError

    def env_kwargs(self) -> dict:
        """The constructor arguments that define this task variant (stored in dataset metadata)."""
        return {}

    @property
    def cost_weights(self) -> np.ndarray:
        """Per-observation weights for a planner's goal-distance cost ``|w * (obs - goal)|``
        that matches ``metrics``'s distance (all ones unless a task says otherwise)."""
        return np.ones(self.obs_dim)

    # -- shared helpers ----------------------------------------------------------------------
    def set_goal(self, goal) -> None:
        """Set the goal used by ``step``'s reward (``-metrics(...)['distance']``) and ``render``."""
        goal = np.asarray(goal, dtype=np.float64)
        if goal.shape != (self.obs_dim,):
            raise ValueError(f"{self.name}: a goal must have the observation's shape ({self.obs_dim},), "
                             f"got {goal.shape}")
        self.goal = goal

    def check_action(self, action) -> np.ndarray:
        """Validate an action and return it as a float64 vector (see the module docstring).

        Raises ``ValueError`` naming the problem for a wrong shape, NaN/inf, a value outside
        the action box (beyond round-off), or a value that is not one of ``discrete_actions``.
        """
        a = np.asarray(action, dtype=np.float64)
        if a.ndim == 0:
            a = a.reshape(1)
        if a.shape != (self.action_dim,):
            raise ValueError(f"{self.name}: an action must have shape ({self.action_dim},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{self.name}: the action {a.tolist()} contains NaN or infinite values")
        lo, hi = self.action_low, self.action_high
        tol = self.action_tolerance * np.maximum(hi - lo, 1.0)
        bad = (a < lo - tol) | (a > hi + tol)
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"{self.name}: action component {i} = {a[i]:g} is outside the action space "
                             f"[{lo[i]:g}, {hi[i]:g}]; clip actions to the bounds "
                             f"(env.action_low / env.action_high)")
        a = np.clip(a, lo, hi)
        if self.discrete_actions is not None:
            values = np.asarray(self.discrete_actions, dtype=np.float64)
            k = int(np.argmin(np.abs(values - a[0])))
            if abs(values[k] - a[0]) > 1e-6:
                raise ValueError(f"{self.name}: action {a[0]:g} is not one of the discrete actions "
                                 f"{self.discrete_actions}")
            a = values[k:k + 1].copy()
        return a

    def _reward_info(self, obs) -> tuple[float, bool, dict]:
        if self.goal is None:
            return 0.0, False, {}
        m = self.metrics(obs, self.goal)
        return -float(m["distance"]), bool(m["success"]), m


def _wrap_angle(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


class PushEnv(TaskEnv):
    """A pymunk scene of dynamic objects on a plane with friction, pushed by a circular pusher.

    Subclasses implement ``_build(rng)`` (add bodies to ``self.space``, set
    ``self.bodies``), ``_observe()`` and ``_draw(canvas)``.

    Parameters (all in workspace units and seconds):
        workspace: side of the square workspace; actions lie in ``[0, workspace]^4``.
        pusher_radius: radius of the pusher disc.
        push_speed: speed of the pusher along a push.
        dt: physics step; one ``space.step(dt)`` per step.
        friction_accel: deceleration that ground friction gives a sliding object
            (``max_force = friction_accel * mass``), i.e. ``mu * g``; high, so pushes are
            nearly quasi-static (an object slides a few units after the pusher stops).
        torque_friction_scale: the friction torque is ``friction_accel * mass * r`` with
            ``r`` this scale times the radius of gyration. Linear and angular friction are
            independent constraints (pymunk has no coupled limit surface), so a push whose
            line passes closer than about ``r`` to the centre of gravity translates without
            turning; 0.5 lets off-centre pushes turn the object.
        rest_speed, rest_angular: an object is at rest below these speeds.
        max_settle_steps: cap on the steps simulated after the pusher stops.
    """

    def __init__(self, workspace: float = 500.0, pusher_radius: float = 10.0, push_speed: float = 500.0,
                 dt: float = 0.01, friction_accel: float = 30000.0, torque_friction_scale: float = 0.5, rest_speed: float = 2.0,
                 rest_angular: float = 0.02, max_settle_steps: int = 100, iterations: int = 10,
                 render_mode: str | None = "rgb_array", render_size: int = 256):
        super().__init__(render_mode)
        self.workspace = float(workspace)
        self.pusher_radius = float(pusher_radius)
        self.push_speed = float(push_speed)
        self.dt = float(dt)
        self.friction_accel = float(friction_accel)
        self.torque_friction_scale = float(torque_friction_scale)
        self.rest_speed = float(rest_speed)
        self.rest_angular = float(rest_angular)
        self.max_settle_steps = int(max_settle_steps)
        self.iterations = int(iterations)
        self.render_size = int(render_size)
        self.action_dim = 4
        self.action_low = np.zeros(4)
        self.action_high = np.full(4, self.workspace)
        self.action_space = gym.spaces.Box(0.0, self.workspace, shape=(4,), dtype=np.float32)
        self.space: pymunk.Space | None = None
        self.bodies: list[pymunk.Body] = []
        self.last_push: tuple[np.ndarray, np.ndarray] | None = None

    # -- scene ---------------------------------------------------------------------------------
    def object_frame_map(self, history: int = 1) -> np.ndarray:
        """The :func:`~nn2mip.models.mlp.relative_input_map` of this task: every keypoint and
        both push points relative to the object's centre (``center_map``), for a
        ``DynamicsMLP(..., input_map=...)`` that cannot depend on where the object is (the
        physics does not: the plane has no walls). Needs an observation of ``(x, y)``
        keypoint pairs and a ``center_map`` (Push-T, rope)."""
        from nn2mip.models.mlp import relative_input_map

        if not hasattr(self, "center_map") or self.obs_dim % 2:
            raise NotImplementedError(f"{self.name}: an object frame needs (x, y) keypoint observations and "
                                      "a center_map(); use the world frame")
        C, _ = self.center_map()
        return relative_input_map(self.obs_dim, 4, history, C,
                                  state_points=[(2 * i, 2 * i + 1) for i in range(self.obs_dim // 2)],
                                  action_points=[(0, 1), (2, 3)])

    def _new_space(self) -> None:
        # A fresh space per episode: chipmunk's results depend on the whole call history,
        # so rebuilding makes an episode depend on its seed only (worker-count independence).
        self.space = pymunk.Space()
        self.space.iterations = self.iterations
        self.space.gravity = (0.0, 0.0)
        self.bodies = []
        self.pusher = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.pusher.position = (-10 * self.workspace, -10 * self.workspace)  # parked far away
        shape = pymunk.Circle(self.pusher, self.pusher_radius)
        shape.friction = 0.5
        shape.elasticity = 0.0
        self.space.add(self.pusher, shape)
        self.pusher_shape = shape

    def _add_ground_friction(self, body: pymunk.Body, radius_of_friction: float | None = None) -> None:
        """Planar Coulomb-like friction between ``body`` and the ground (tank-demo style)."""
        static = self.space.static_body
        pivot = pymunk.PivotJoint(static, body, (0, 0), (0, 0))
        pivot.max_bias = 0.0  # velocity-level only: resist sliding, never pull back
        pivot.max_force = self.friction_accel * body.mass
        gear = pymunk.GearJoint(static, body, 0.0, 1.0)
        gear.max_bias = 0.0
        rho = (radius_of_friction if radius_of_friction is not None
               else self.torque_friction_scale * math.sqrt(body.moment / body.mass))
        gear.max_force = self.friction_accel * body.mass * rho  # a torque for a gear joint
        # anchor the pivot at the centre of gravity so linear friction does not create torque
        pivot.anchor_b = body.center_of_gravity
        self.space.add(pivot, gear)

    # -- gymnasium API -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode: a fresh scene drawn from ``seed`` and a goal from the same stream.

        ``options={"goal": g}`` sets the goal instead of sampling one.
        """
        super().reset(seed=seed)
        self._new_space()
        self._build(self.np_random)
        goal = (options or {}).get("goal")
        self.set_goal(self.sample_goal(self.np_random) if goal is None else goal)
        self.last_push = None
        obs = self._observe()
        return obs.astype(np.float32), self._info()

    def step(self, action):
        """Execute one push; returns ``(obs, reward, terminated, truncated, info)``.

        The reward is minus the goal distance; ``terminated`` is the goal's success test.
        """
        if self.space is None:
            raise RuntimeError(f"{self.name}: call reset() before step()")
        a = self.check_action(action)
        start, end = a[:2], a[2:]
        free = self.free_point(start)
        info = self._push(free, end)
        info["start"] = free
        info["start_adjusted"] = bool(np.any(np.abs(free - start) > 1e-9))
        self.last_push = (free, end.copy())
        obs = self._observe()
        if not np.all(np.isfinite(obs)):  # should never happen; never hand out garbage silently
            raise RuntimeError(f"{self.name}: the simulation produced non-finite state after action "
                               f"{a.tolist()}; please report this with the seed")
        reward, success, m = self._reward_info(obs)
        info.update(self._info())
        info["metrics"] = m
        return obs.astype(np.float32), reward, success, False, info

    def _info(self) -> dict:
        return {}

    # -- pushing ---------------------------------------------------------------------------------
    def free_point(self, p, margin: float = 0.5, max_iter: int = 25) -> np.ndarray:
        """The point nearest ``p`` (found by pushing out along surface normals) where the pusher
        disc overlaps no object."""
        p = np.array(p, dtype=np.float64)
        need = self.pusher_radius + margin
        for _ in range(max_iter):
            hits = [q for q in self.space.point_query(tuple(p), need, pymunk.ShapeFilter())
                    if q.shape is not None and q.shape.body is not self.pusher]
            hits = [q for q in hits if q.distance < need - 1e-9]
            if not hits:
                return p
            q = min(hits, key=lambda q: q.distance)
            g = np.array(q.gradient)
            n = np.linalg.norm(g)
            g = g / n if n > 1e-12 else np.array([1.0, 0.0])
            p = np.array(q.point) + g * (need + 1e-6)
        return p

    def _push(self, start, end) -> dict:
        pusher = self.pusher
        pusher.position = tuple(start)
        pusher.velocity = (0.0, 0.0)
        self.space.reindex_shapes_for_body(pusher)
        d = np.asarray(end) - np.asarray(start)
        length = float(np.hypot(*d))
        n_push = int(math.ceil(length / (self.push_speed * self.dt))) if length > 1e-9 else 0
        if n_push:
            pusher.velocity = tuple(d / (n_push * self.dt))
        for _ in range(n_push):
            self.space.step(self.dt)
        pusher.velocity = (0.0, 0.0)
        pusher.position = tuple(end)  # remove round-off drift
        settle = 0
        while settle < self.max_settle_steps and not self._at_rest():
            self.space.step(self.dt)
            settle += 1
        # park the pusher away so it is not part of the next state (the observation omits it)
        pusher.position = (-10 * self.workspace, -10 * self.workspace)
        self.space.reindex_shapes_for_body(pusher)
        return {"push_steps": n_push, "settle_steps": settle}

    def _at_rest(self) -> bool:
        rs2 = self.rest_speed ** 2
        for b in self.bodies:
            v = b.velocity
            if v.x * v.x + v.y * v.y > rs2 or abs(b.angular_velocity) > self.rest_angular:
                return False
        return True

    def _push_through(self, rng, target, direction, approach=(1.0, 40.0), past=(-10.0, 100.0)):
        """A random push along ``direction`` towards ``target`` (a point inside an object).

        The pusher disc's first contact on that line is found by a segment query; the push
        starts ``approach`` (uniform range) before it and ends ``past`` (uniform range) after
        it, so with the defaults about nine in ten pushes touch. Returns the action (clipped
        to the workspace) and the distance travelled past the contact.
        """
        direction = np.asarray(direction, float) / np.linalg.norm(direction)
        target = np.asarray(target, float)
        far = target - direction * 2 * self.workspace
        hit = self.space.segment_query_first(tuple(far), tuple(target), self.pusher_radius, pymunk.ShapeFilter())
        contact = target if hit is None else far + hit.alpha * (target - far)
        start = contact - direction * rng.uniform(*approach)
        travel = rng.uniform(*past)
        end = contact + direction * travel
        return np.clip(np.concatenate([start, end]), 0.0, self.workspace), max(travel, 0.0)

    def _sample_push(self, rng, pick, margin: float, tries: int = 20) -> np.ndarray:
        """A random push from ``pick(rng) -> (target, direction, center)`` that is not expected to
        move ``center`` (the pushed object's centre) closer than ``margin`` to the workspace's
        edge, so random data stay inside the workspace. Resamples up to ``tries`` times, then
        pushes towards the workspace centre."""
        lo, hi = margin, self.workspace - margin
        for _ in range(tries):
            target, direction, center = pick(rng)
            direction = np.asarray(direction, float) / np.linalg.norm(direction)
            action, travel = self._push_through(rng, target, direction)
            moved = np.asarray(center) + direction * travel
            if np.all(moved >= lo) and np.all(moved <= hi):
                return action
        towards = self.workspace / 2 - np.asarray(center, float)
        if np.linalg.norm(towards) < 1e-9:
            towards = direction
        return self._push_through(rng, target, towards)[0]

    # -- rendering -----------------------------------------------------------------------------
    def render(self):
        """An RGB image (``render_size`` square, uint8) of the scene, goal and last push."""
        canvas = Canvas(self.render_size, self.workspace)
        self._draw_goal(canvas)
        self._draw(canvas)
        if self.last_push is not None:
            s, e = self.last_push
            canvas.line(s, e, (60, 60, 60), width=2.0)
            canvas.disc(e, self.pusher_radius, (30, 30, 30))
        return canvas.image

    def _draw_goal(self, canvas: "Canvas") -> None:
        pass

    def _draw_shapes(self, canvas: "Canvas", body: pymunk.Body, color) -> None:
        for shape in body.shapes:
            if isinstance(shape, pymunk.Poly):
                pts = [body.local_to_world(v) for v in shape.get_vertices()]
                canvas.polygon(np.array(pts), color)
            elif isinstance(shape, pymunk.Circle):
                canvas.disc(np.array(body.local_to_world(shape.offset)), shape.radius, color)


class Canvas:
    """A tiny numpy rasteriser (no window, no GUI backend): convex polygons, discs, lines."""

    def __init__(self, size: int, workspace: float, background=(245, 245, 245)):
        self.size = size
        self.scale = size / workspace
        self.image = np.empty((size, size, 3), dtype=np.uint8)
        self.image[:] = background
        c = (np.arange(size) + 0.5) / self.scale
        # image row 0 is the top: flip y so the workspace has y pointing up
        self.X, self.Y = np.meshgrid(c, workspace - c)

    def _paint(self, mask, color, alpha: float = 1.0):
        if alpha >= 1.0:
            self.image[mask] = color
        else:
            old = self.image[mask].astype(np.float64)
            self.image[mask] = (alpha * np.asarray(color) + (1 - alpha) * old).astype(np.uint8)

    def polygon(self, pts, color, alpha: float = 1.0):
        """Fill a convex polygon given by its vertices (either orientation)."""
        pts = np.asarray(pts, dtype=np.float64)
        area = np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
        sign = 1.0 if area >= 0 else -1.0
        mask = np.ones(self.X.shape, dtype=bool)
        for a, b in zip(pts, np.roll(pts, -1, axis=0)):
            mask &= sign * ((b[0] - a[0]) * (self.Y - a[1]) - (b[1] - a[1]) * (self.X - a[0])) >= 0
        self._paint(mask, color, alpha)

    def disc(self, center, radius, color, alpha: float = 1.0):
        mask = (self.X - center[0]) ** 2 + (self.Y - center[1]) ** 2 <= radius ** 2
        self._paint(mask, color, alpha)

    def ring(self, center, radius, color, width: float = 2.0):
        r = np.sqrt((self.X - center[0]) ** 2 + (self.Y - center[1]) ** 2)
        self._paint(np.abs(r - radius) <= width / self.scale, color)

    def line(self, a, b, color, width: float = 2.0):
        a, b = np.asarray(a, float), np.asarray(b, float)
        d = b - a
        L2 = float(d @ d)
        t = np.zeros_like(self.X) if L2 == 0 else np.clip(((self.X - a[0]) * d[0] + (self.Y - a[1]) * d[1]) / L2, 0, 1)
        dist2 = (self.X - a[0] - t * d[0]) ** 2 + (self.Y - a[1] - t * d[1]) ** 2
        self._paint(dist2 <= (width / self.scale) ** 2, color)
