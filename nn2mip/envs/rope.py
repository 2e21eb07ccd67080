"""Rope: push a rope lying on a table into a goal shape (substitute for the paper's FleX rope).

The rope is a chain of ``n_segments`` rigid boxes (``length / n_segments`` long,
``thickness`` wide) joined end to end by pivot joints. Adjacent segments carry a damped
rotary spring (bending stiffness) and a rotary limit (no kinks sharper than ``max_bend``
per joint); every segment has planar ground friction. Rope segments do not collide with
each other (no self-collision), only with the pusher.

The observation is ``n_keypoints`` (4, or 8 as in the paper's appendix) points evenly
spaced by arc length along the rope's centre line, ends included, ``(x, y)`` each. A goal
is the keypoints of a random constant-curvature shape of the rope's length; ``metrics``
reports the mean keypoint distance and success below ``success_threshold``.

Known limitation: after a push the chain's joints relax slowly, so "at rest" is a segment
speed below ``rest_speed`` (3 units/s) rather than zero; simulating on would move the
keypoints by a further ~0.5 units (median; ~4 units at worst, measured over 64 random pushes).
"""

from __future__ import annotations

import numpy as np
import pymunk

from nn2mip.envs.base import PushEnv
from nn2mip.envs.push_t import pymunk_obs_space


class RopeEnv(PushEnv):
    """The rope task; see the module docstring. Extra keyword arguments go to :class:`PushEnv`."""

    name = "rope"

    def __init__(self, n_keypoints: int = 4, n_segments: int = 12, length: float = 240.0, thickness: float = 10.0,
                 bend_stiffness: float = 2.0e4, bend_damping: float = 2.0e2, max_bend: float = 1.2,
                 success_threshold: float = 10.0, iterations: int = 20, rest_speed: float = 3.0,
                 rest_angular: float = 0.3, edge_margin: float = 40.0, **kw):
        # a rope creeps slowly while its joints relax: rest thresholds a segment tip speed of ~3
        super().__init__(iterations=iterations, rest_speed=rest_speed, rest_angular=rest_angular, **kw)
        if n_keypoints < 2:
            raise ValueError(f"rope: n_keypoints must be at least 2, got {n_keypoints}")
        if n_segments < 2:
            raise ValueError(f"rope: n_segments must be at least 2, got {n_segments}")
        self.n_keypoints, self.n_segments = int(n_keypoints), int(n_segments)
        self.length, self.thickness = float(length), float(thickness)
        self.seg_len = self.length / self.n_segments
        self.bend_stiffness, self.bend_damping, self.max_bend = float(bend_stiffness), float(bend_damping), float(max_bend)
        self.success_threshold = float(success_threshold)
        self.edge_margin = float(edge_margin)
        self.obs_dim = 2 * self.n_keypoints
        self.obs_names = [f"kp{i}_{a}" for i in range(self.n_keypoints) for a in "xy"]
        self.observation_space = pymunk_obs_space(self.obs_dim, self.workspace)
        self._fractions = np.linspace(0.0, 1.0, self.n_keypoints)

    def env_kwargs(self) -> dict:
        return {"n_keypoints": self.n_keypoints, "n_segments": self.n_segments, "length": self.length,
                "workspace": self.workspace, "pusher_radius": self.pusher_radius}

    def center_map(self):
        """``(C (2, obs_dim), c0 (2,))`` with ``C @ obs + c0`` the mean of the keypoints: the rope's
        centre, linear in the observation (for :class:`nn2mip.control.region.PushRegion`)."""
        C = np.zeros((2, self.obs_dim))
        C[0, 0::2] = 1.0 / self.n_keypoints
        C[1, 1::2] = 1.0 / self.n_keypoints
        return C, np.zeros(2)

    # -- shapes -----------------------------------------------------------------------------
    def _sample_arc(self, rng) -> np.ndarray:
        """Centre-line points (n_segments + 1, 2) of a random arc (total turn up to +-pi)."""
        turn = rng.uniform(-np.pi, np.pi)
        heading0 = rng.uniform(-np.pi, np.pi)
        s = np.linspace(0.0, 1.0, self.n_segments + 1)
        # integrate the heading exactly per chord so every chord has the segment's length
        mid = heading0 + turn * (s[:-1] + s[1:]) / 2
        steps = self.seg_len * np.stack([np.cos(mid), np.sin(mid)], 1)
        pts = np.vstack([np.zeros(2), np.cumsum(steps, axis=0)])
        centre = self.workspace / 2 + rng.uniform(-80.0, 80.0, size=2)
        return pts - pts.mean(axis=0) + centre

    def _keypoints_of_polyline(self, pts) -> np.ndarray:
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        s = self._fractions * cum[-1]
        kp = np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], 1)
        return kp.reshape(-1)

    def centerline(self) -> np.ndarray:
        """The rope's joint points, (n_segments + 1, 2), from the simulation."""
        half = self.seg_len / 2
        pts = [np.array(b.local_to_world((-half, 0.0))) for b in self.bodies]
        pts.append(np.array(self.bodies[-1].local_to_world((half, 0.0))))
        return np.array(pts)

    # -- scene ------------------------------------------------------------------------------
    def _build(self, rng) -> None:
        self._place(self._sample_arc(rng))

    def _place(self, pts) -> None:
        self.bodies = []
        mass = 1.0 / self.n_segments
        half = self.seg_len / 2
        flt = pymunk.ShapeFilter(group=1)  # same group: no collisions inside the rope
        moment = pymunk.moment_for_box(mass, (self.seg_len, self.thickness))
        for a, b in zip(pts[:-1], pts[1:]):
            body = pymunk.Body(mass, moment)
            body.position = tuple((a + b) / 2)
            body.angle = float(np.arctan2(b[1] - a[1], b[0] - a[0]))
            shape = pymunk.Poly.create_box(body, (self.seg_len, self.thickness))
            shape.friction = 0.5
            shape.elasticity = 0.0
            shape.filter = flt
            self.space.add(body, shape)
            self._add_ground_friction(body)
            self.bodies.append(body)
        for a, b in zip(self.bodies[:-1], self.bodies[1:]):
            joint = pymunk.PivotJoint(a, b, (half, 0.0), (-half, 0.0))
            spring = pymunk.DampedRotarySpring(a, b, 0.0, self.bend_stiffness * mass, self.bend_damping * mass)
            limit = pymunk.RotaryLimitJoint(a, b, -self.max_bend, self.max_bend)
            for c in (joint, spring, limit):
                c.collide_bodies = False
            self.space.add(joint, spring, limit)

    def _observe(self) -> np.ndarray:
        return self._keypoints_of_polyline(self.centerline())

    # -- task -------------------------------------------------------------------------------
    def sample_goal(self, rng) -> np.ndarray:
        """Keypoints of a random arc-shaped rope near the workspace centre."""
        return self._keypoints_of_polyline(self._sample_arc(rng))

    def sample_action(self, rng) -> np.ndarray:
        """A push through a random rope segment, roughly across the rope (about nine in ten
        touch), resampled when it would push the rope towards the workspace's edge."""
        def pick(rng):
            b = self.bodies[rng.integers(self.n_segments)]
            target = np.array(b.local_to_world((rng.uniform(-0.5, 0.5) * self.seg_len, 0.0)))
            normal = b.angle + np.pi / 2 + rng.choice([0.0, np.pi]) + rng.uniform(-np.pi / 4, np.pi / 4)
            return target, np.array([np.cos(normal), np.sin(normal)]), target

        return self._sample_push(rng, pick, margin=self.edge_margin)

    def metrics(self, obs, goal) -> dict:
        """Mean keypoint distance and success (batched: (..., 2K))."""
        obs, goal = np.asarray(obs, np.float64), np.asarray(goal, np.float64)
        shape = np.broadcast_shapes(obs.shape, goal.shape)
        d = np.linalg.norm((obs - goal).reshape(*shape[:-1], -1, 2), axis=-1).mean(axis=-1)
        out = {"distance": d, "success": d < self.success_threshold}
        return {k: (v.item() if np.ndim(v) == 0 else v) for k, v in out.items()}

    # -- drawing ----------------------------------------------------------------------------
    def _draw_goal(self, canvas) -> None:
        if self.goal is not None:
            kp = self.goal.reshape(-1, 2)
            for a, b in zip(kp[:-1], kp[1:]):
                canvas.line(a, b, (120, 200, 120), width=3.0)
            for p in kp:
                canvas.disc(p, 5.0, (80, 160, 80))

    def _draw(self, canvas) -> None:
        for b in self.bodies:
            self._draw_shapes(canvas, b, (230, 120, 160))
        for p in self._observe().reshape(-1, 2):
            canvas.disc(p, 4.0, (90, 30, 60))
