"""Push-T with obstacles: push the T to its goal pose without touching static convex obstacles.

The T, the pusher, the observation (four keypoints, 8 numbers) and the physics of free pushes
are those of :class:`~nn2mip.envs.push_t.PushTEnv`, so push-T data and models serve here
unchanged. Each episode adds static convex polygons (boxes by default) between the start and
the goal. They are solid: the T or the pusher that meets one is stopped by it. A pymunk
collision handler counts every contact: ``collisions`` holds ``contacts`` (contact begin
events, T and pusher), ``t_contacts``, ``pusher_contacts`` and ``steps`` (pushes during which
the T or the pusher touched an obstacle), reset with the episode.

Scenes (``obstacles=None``): the start pose is drawn as in push-T (within ``start_margin`` of
the edge); the goal lies ``distance`` (a range) away in a random direction, turned by at most
``max_turn`` from the start's angle. Halfway stands a gate: two boxes (half sides
``half_size``, along and across the line) aligned with the line from start to goal, their inner
faces ``gap`` apart (a range), the gate's middle shifted by ``shift`` (a range) to the side of
the line. The T (about 120 across whichever way it turns) passes only when the plan steers it
through the gap in a suitable orientation; ``n_obstacles=1`` keeps one of the two boxes.
Start and goal are kept at least ``clearance`` from every box, and the boxes inside the
workspace (``inside=True``; ``False``: each box runs past the workspace's edge, a wall). ``obstacles=[vertices, ...]``
fixes the obstacles for every episode instead.

``scene`` picks the defaults of these options from :data:`SCENES` (an explicit option wins):

* ``"gate"`` (default): the gate above, wide (190-230) and near the line; the straight push
  passes in most scenes.
* ``"narrow_gate"``: a gap of 160-180, so the T (120 across with its bar across the gap) has
  20-30 to spare on each side.
* ``"offset_gate"``: the gate shifted 110-150 to a random side (``shift_sides``) and only scenes
  whose straight path is blocked (``blocked``): the T's origin (its bar's centre) moved straight from start to goal
  would pass within ``blocked_margin`` (60, the T's half width) of a box, so the straight push
  hits it; the T goes through the gap or around the box.
* ``"wall"``: a wall across the line (two boxes 400 long, each running past the workspace's
  edge, ``inside=False``, so there is no way around) with an opening of 220-250 shifted 100-140
  to a random side, straight path blocked; start and goal 200-240 apart.

Every scene leaves a way through: the T at ``gate["centre"]`` with its bar across the gap
(:meth:`passage_pose`) keeps ``(gap - 120) / 2`` from both boxes (the presets' gaps are at
least 160; a gap not above 120 is refused); ``gate`` (centre, unit direction from start to goal, gap) describes the episode's gate.

:meth:`body_point_maps` gives points along the T's bar and stem axes as linear maps of the
observation (:meth:`pusher_point_maps`, points along a push, of the action); kept ``margin`` (about 25 with the default spacing) outside the obstacles they keep
the whole body clear (:class:`~nn2mip.control.obstacles.ObstacleConstraint`).

``metrics`` are push-T's (``distance``, ``success`` under ``success_threshold``); the
experiment (:mod:`nn2mip.experiments.obstacles`) counts an episode a success when it reached
the goal and ``collisions["contacts"] == 0``.
"""

from __future__ import annotations

import numpy as np
import pymunk

from nn2mip.envs.push_t import BAR, PushTEnv
from nn2mip.errors import Nn2mipError

OBSTACLE_TYPE = 7  # pymunk collision types: obstacles, the T's shapes, the pusher
T_TYPE = 8
PUSHER_TYPE = 9


def convex_faces(vertices) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals ``(K, 2)`` and offsets ``(K,)`` of a convex polygon: the polygon
    is ``{p : normals @ p <= offsets}``. Vertices in either orientation; a non-convex or
    degenerate polygon is a ValueError."""
    v = np.asarray(vertices, float)
    if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3:
        raise ValueError(f"an obstacle needs at least 3 vertices (x, y); got shape {v.shape}")
    edges = np.roll(v, -1, axis=0) - v
    cross = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
    if np.all(cross < -1e-9):
        v = v[::-1]  # clockwise: reverse
        edges = np.roll(v, -1, axis=0) - v
    elif not np.all(cross > 1e-9):
        raise ValueError(f"obstacle {v.tolist()} is not strictly convex (or has repeated vertices); "
                         "split it into convex polygons")
    n = np.stack([edges[:, 1], -edges[:, 0]], axis=1)  # counter-clockwise: (dy, -dx) points out
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return n, np.einsum("kd,kd->k", n, v)


def penetration(points, vertices, margin: float = 0.0) -> np.ndarray:
    """How deep points ``(..., 2)`` lie inside the polygon grown by ``margin`` (0 outside):
    ``max(0, min_k (offset_k + margin - normal_k . p))``."""
    n, b = convex_faces(vertices)
    return np.maximum(np.min(b + margin - np.asarray(points, float) @ n.T, axis=-1), 0.0)


def box(center, half_size, angle: float = 0.0) -> np.ndarray:
    """The 4 vertices (counter-clockwise) of a box of half sides ``half_size`` turned by ``angle``."""
    hx, hy = np.broadcast_to(np.asarray(half_size, float), (2,))
    c, s = np.cos(angle), np.sin(angle)
    local = np.array([(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)])
    return local @ np.array([[c, s], [-s, c]]) + np.asarray(center, float)


class SceneError(Nn2mipError, ValueError):
    """Scene options that cannot make a scene (an unknown preset, a range that is not positive)."""


#: scene presets: the sampler's options (see the module doc); "gate" is the default
SCENES = {
    "gate": {"distance": (160.0, 200.0), "max_turn": np.pi / 4, "half_size": (20.0, 40.0), "gap": (190.0, 230.0),
             "shift": (-30.0, 30.0), "shift_sides": False, "blocked": False, "blocked_margin": 60.0, "inside": True},
    "narrow_gate": {"gap": (160.0, 180.0)},
    "offset_gate": {"gap": (190.0, 230.0), "shift": (110.0, 150.0), "shift_sides": True, "blocked": True},
    "wall": {"distance": (200.0, 240.0), "half_size": (20.0, 200.0), "gap": (220.0, 250.0), "shift": (100.0, 140.0),
             "shift_sides": True, "blocked": True, "inside": False},
}


class PushTObstaclesEnv(PushTEnv):
    """Push-T among static convex obstacles; see the module docstring. Other keyword arguments
    go to :class:`PushTEnv`."""

    name = "push_t_obstacles"

    def __init__(self, obstacles=None, n_obstacles: int = 2, scene: str = "gate", distance=None,
                 max_turn: float | None = None, half_size=None, gap=None, shift=None, shift_sides: bool | None = None,
                 blocked: bool | None = None, blocked_margin: float | None = None, inside: bool | None = None,
                 clearance: float = 15.0, start_margin: float = 120.0, **kw):
        super().__init__(**kw)
        if scene not in SCENES:
            raise SceneError(f"unknown scene {scene!r}; choose one of {', '.join(SCENES)}")
        given = {"distance": distance, "max_turn": max_turn, "half_size": half_size, "gap": gap, "shift": shift,
                 "shift_sides": shift_sides, "blocked": blocked, "blocked_margin": blocked_margin, "inside": inside}
        opts = {**SCENES["gate"], **SCENES[scene], **{k: v for k, v in given.items() if v is not None}}
        self.scene = scene
        self.fixed_obstacles = None if obstacles is None else [np.asarray(o, float) for o in obstacles]
        for o in self.fixed_obstacles or []:
            convex_faces(o)  # a bad polygon fails here, not in the first episode
        if n_obstacles not in (1, 2):
            raise ValueError(f"n_obstacles must be 1 or 2 (one box of the gate, or both); got {n_obstacles}")
        self.n_obstacles = int(n_obstacles)
        self.distance = tuple(float(x) for x in opts["distance"])
        self.max_turn = float(opts["max_turn"])
        self.half_size = np.broadcast_to(np.asarray(opts["half_size"], float), (2,)).copy()
        self.gap, self.shift = tuple(map(float, opts["gap"])), tuple(map(float, opts["shift"]))
        self.shift_sides, self.blocked = bool(opts["shift_sides"]), bool(opts["blocked"])
        self.blocked_margin, self.inside = float(opts["blocked_margin"]), bool(opts["inside"])
        if min(self.gap) <= 0 or min(self.distance) <= 0 or min(self.half_size) <= 0:
            raise SceneError(f"gap, distance and half_size must be positive; got gap={self.gap}, "
                             f"distance={self.distance}, half_size={self.half_size.tolist()}")
        if self.fixed_obstacles is None and min(self.gap) <= BAR[0] * self.scale:
            raise SceneError(f"a gap of {min(self.gap):g} does not let the T ({BAR[0] * self.scale:g} across) "
                             "through; widen gap")
        self.clearance = float(clearance)
        self.start_margin = float(start_margin)
        self.obstacles: list[np.ndarray] = []
        self.gate: dict | None = None
        self.collisions = {"contacts": 0, "t_contacts": 0, "pusher_contacts": 0, "steps": 0}
        self._scene_goal = None

    def env_kwargs(self) -> dict:
        return {**super().env_kwargs(), "n_obstacles": self.n_obstacles, "scene": self.scene}

    # -- scene --------------------------------------------------------------------------------
    def _body_points_of_pose(self, pose, spacing: float = 10.0) -> np.ndarray:
        """Dense points covering the T at ``pose`` (for the clearance test of scenes)."""
        pts = []
        s = self.scale
        xs = np.arange(-60 * s, 60 * s + 1e-9, spacing)
        ys = np.arange(-15 * s, 15 * s + 1e-9, spacing)
        pts += [(x, y) for x in xs for y in ys]
        xs = np.arange(-15 * s, 15 * s + 1e-9, spacing)
        ys = np.arange(15 * s, 105 * s + 1e-9, spacing)
        pts += [(x, y) for x in xs for y in ys]
        pts = np.array(pts)
        x, y, th = pose
        c, sn = np.cos(th), np.sin(th)
        return pts @ np.array([[c, sn], [-sn, c]]) + (x, y)

    def _clear(self, poses, obstacles) -> bool:
        for pose in poses:
            pts = self._body_points_of_pose(pose)
            if any(penetration(pts, o, self.clearance).max() > 0 for o in obstacles):
                return False
        return True

    def _blocks(self, start, goal_xy, obstacles) -> bool:
        """Whether the T's origin moved straight from ``start`` to ``goal_xy`` passes within
        ``blocked_margin`` of an obstacle (the straight push would hit it)."""
        line = start[:2] + np.linspace(0.0, 1.0, 41)[:, None] * (goal_xy - start[:2])
        return any(penetration(line, o, self.blocked_margin).max() > 0 for o in obstacles)

    def _sample_scene(self, rng, tries: int = 400):
        """``(start pose, goal pose, obstacles, gate)`` of a random scene (see the module doc)."""
        m = self.start_margin
        lo, hi = m, self.workspace - m
        for _ in range(tries):
            start = np.array([rng.uniform(lo, hi), rng.uniform(lo, hi), rng.uniform(-np.pi, np.pi)])
            phi = rng.uniform(-np.pi, np.pi)
            d = np.array([np.cos(phi), np.sin(phi)])
            goal_xy = start[:2] + rng.uniform(*self.distance) * d
            if np.any(goal_xy < 0.5 * lo) or np.any(goal_xy > self.workspace - 0.5 * lo):
                continue
            goal = np.array([*goal_xy, start[2] + rng.uniform(-self.max_turn, self.max_turn)])
            gate = None
            if self.fixed_obstacles is not None:
                obstacles = self.fixed_obstacles
            else:
                normal = np.array([-d[1], d[0]])
                shift = rng.uniform(*self.shift)
                gap = rng.uniform(*self.gap)
                mid = (start[:2] + goal_xy) / 2 + shift * normal
                across = gap / 2 + self.half_size[1]
                sides = [1.0, -1.0][:self.n_obstacles] if rng.uniform() < 0.5 else [-1.0, 1.0][:self.n_obstacles]
                if self.shift_sides and rng.uniform() < 0.5:  # drawn last: the default scenes keep their draws
                    mid = mid - 2 * shift * normal
                obstacles = [box(mid + sd * across * normal, self.half_size, phi) for sd in sides]
                gate = {"centre": mid, "direction": d, "gap": gap}
            within = [np.all((o >= 0) & (o <= self.workspace)) for o in obstacles]
            # inside: every box within the workspace; else (a wall) every box reaching past its edge
            placed = all(within) if self.inside else not any(within)
            if not placed or (self.blocked and not self._blocks(start, goal_xy, obstacles)):
                continue
            if self._clear((start, goal), obstacles):
                return start, goal, [np.asarray(o, float) for o in obstacles], gate
        raise RuntimeError(f"{self.name}: no scene with start and goal {self.clearance:g} clear of the obstacles "
                           f"in {tries} tries; lower clearance or move the obstacles")

    def passage_pose(self) -> np.ndarray:
        """A pose ``(x, y, angle)`` of the T in the gate's opening, its bar across the gap and its
        stem towards the goal: ``(gap - 120) / 2`` clear of both boxes (a generated scene only)."""
        if self.gate is None:
            raise RuntimeError(f"{self.name}: passage_pose needs a generated scene (reset first; not with "
                               "fixed obstacles)")
        d = self.gate["direction"]
        # the T's frame: x along the bar, y along the stem; the stem along d puts the bar along the normal
        return np.array([*self.gate["centre"], np.arctan2(d[1], d[0]) - np.pi / 2])

    def _sample_pose(self, rng) -> np.ndarray:
        if getattr(self, "_pending_start", None) is not None:
            pose, self._pending_start = self._pending_start, None
            return pose
        return super()._sample_pose(rng)

    def _build(self, rng) -> None:
        start, goal, self.obstacles, self.gate = self._sample_scene(rng)
        self._scene_goal = self.keypoints_of_pose(goal)
        self._pending_start = start
        super()._build(rng)
        for shape in self.body.shapes:
            shape.collision_type = T_TYPE
        self.pusher_shape.collision_type = PUSHER_TYPE
        static = self.space.static_body
        for verts in self.obstacles:
            shape = pymunk.Poly(static, [tuple(p) for p in verts])
            shape.friction, shape.elasticity = 0.5, 0.0
            shape.collision_type = OBSTACLE_TYPE
            self.space.add(shape)
        self.collisions = {"contacts": 0, "t_contacts": 0, "pusher_contacts": 0, "steps": 0}

        def begin(arbiter, space, data):
            a, b = (s.collision_type for s in arbiter.shapes)
            self.collisions["contacts"] += 1
            self.collisions["pusher_contacts" if PUSHER_TYPE in (a, b) else "t_contacts"] += 1

        def touching(arbiter, space, data):  # every physics step in contact, not only the first
            self._touched = True

        for other in (T_TYPE, PUSHER_TYPE):
            self.space.on_collision(OBSTACLE_TYPE, other, begin=begin, pre_solve=touching)

    def sample_goal(self, rng) -> np.ndarray:
        """The scene's goal (drawn with the scene at ``reset``); before any reset, a push-T goal."""
        if self._scene_goal is not None:
            return self._scene_goal.copy()
        return super().sample_goal(rng)

    def reset(self, *, seed=None, options=None):
        """A fresh scene (start, goal, obstacles) from ``seed``; ``options={"goal": g}`` replaces
        the scene's goal."""
        self._scene_goal = None
        return super().reset(seed=seed, options=options)

    def step(self, action):
        self._touched = False
        out = super().step(action)
        if self._touched:
            self.collisions["steps"] += 1
            out[4]["collisions"] = dict(self.collisions)  # the parent's info was taken before this count
        return out

    def _info(self) -> dict:
        return {"collisions": dict(self.collisions)}

    # -- planning helpers ---------------------------------------------------------------------
    def body_point_maps(self, bar: int = 5, stem: int = 3) -> np.ndarray:
        """Maps ``(k, 2, 8)``: ``maps[j] @ obs`` is a point of the T — ``bar`` points evenly
        along the bar's axis (its tips included) and ``stem`` along the stem's axis (its tip
        included). Exact for rigid keypoints: a point ``(x, y)`` of the T's frame is
        ``centre + x / 60 (right tip - centre) + y / 105 (stem tip - centre)`` (times scale)."""
        half_bar = self.local_keypoints[1, 0]
        stem_len = self.local_keypoints[3, 1]
        local = [(x, 0.0) for x in np.linspace(-half_bar, half_bar, bar)]
        local += [(0.0, y) for y in np.linspace(stem_len, 0.0, stem, endpoint=False)[::-1]]
        maps = []
        for x, y in local:
            w = np.zeros(4)  # weights of the keypoints: left, right, centre, stem tip
            w[1] += x / half_bar
            w[3] += y / stem_len
            w[2] += 1.0 - x / half_bar - y / stem_len
            M = np.zeros((2, 8))
            for k in range(4):
                M[0, 2 * k], M[1, 2 * k + 1] = w[k], w[k]
            maps.append(M)
        return np.array(maps)

    def pusher_point_maps(self, n: int = 3) -> np.ndarray:
        """Maps ``(n, 2, 4)``: ``maps[j] @ action`` are ``n`` points evenly along the push, from its
        start to its end (the pusher's centre sweeps that segment; keep them ``pusher_radius``
        plus a margin outside an obstacle)."""
        maps = []
        for lam in np.linspace(0.0, 1.0, n):
            M = np.zeros((2, 4))
            M[0, 0], M[1, 1], M[0, 2], M[1, 3] = 1 - lam, 1 - lam, lam, lam
            maps.append(M)
        return np.array(maps)

    # -- drawing ------------------------------------------------------------------------------
    def _draw(self, canvas) -> None:
        for verts in self.obstacles:
            canvas.polygon(verts, (90, 90, 110))
        super()._draw(canvas)
