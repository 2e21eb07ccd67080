"""Push-T: push a T-shaped object to a target pose (the paper's object-pushing task).

The T is a bar 120 x 30 with a stem 30 x 90 below its middle (workspace units, workspace
500 x 500 by default; ``scale`` resizes the T). In the T's own frame the bar's centre is
the origin, the bar runs along x and the stem points along +y. The observation is four
keypoints of the T, ``(x, y)`` each, in the order: bar left tip ``(-60, 0)``, bar right tip
``(60, 0)``, bar centre ``(0, 0)``, stem tip ``(0, 105)`` (times ``scale``).

A goal is the keypoints of a target pose (``sample_goal``). ``metrics`` reports the mean
keypoint distance (``"distance"``), the position error of the bar centre, the angle error
(pose fitted to the keypoints), and success when the mean keypoint distance is below
``success_threshold``.
"""

from __future__ import annotations

import numpy as np
import pymunk

from nn2mip.envs.base import PushEnv, _wrap_angle

BAR = (120.0, 30.0)
STEM = (30.0, 90.0)


def _check_sample_region(region: dict) -> dict:
    keys = ("radius", "max_push", "end_radius")
    try:
        out = {k: np.broadcast_to(np.asarray(region[k], float), (2,)).copy() for k in keys}
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"sample_region must give {', '.join(keys)} (a number or 2 per key, as "
                         f"PushRegion.describe() does); got {region!r}") from None
    if any(np.any(~np.isfinite(v) | (v <= 0)) for v in out.values()):
        raise ValueError(f"sample_region bounds must be positive and finite; got {region!r}")
    if np.any(out["end_radius"] - out["max_push"] > out["radius"]):
        raise ValueError("sample_region: no start lies within radius of the centre and max_push of every end: "
                         "raise radius or max_push")
    return out


class PushTEnv(PushEnv):
    """The T-pushing task; see the module docstring. Extra keyword arguments go to :class:`PushEnv`."""

    name = "push_t"

    def __init__(self, scale: float = 1.0, success_threshold: float = 15.0, init_margin: float = 150.0,
                 edge_margin: float = 80.0, sample_region: dict | None = None, **kw):
        super().__init__(**kw)
        self.edge_margin = float(edge_margin)
        self.sample_region = None if sample_region is None else _check_sample_region(sample_region)
        self.scale = float(scale)
        self.success_threshold = float(success_threshold)
        self.init_margin = float(init_margin)
        s = self.scale
        bw, bh = BAR[0] * s, BAR[1] * s
        sw, sh = STEM[0] * s, STEM[1] * s
        self._bar = [(-bw / 2, -bh / 2), (bw / 2, -bh / 2), (bw / 2, bh / 2), (-bw / 2, bh / 2)]
        self._stem = [(-sw / 2, bh / 2), (sw / 2, bh / 2), (sw / 2, bh / 2 + sh), (-sw / 2, bh / 2 + sh)]
        self.local_keypoints = np.array([(-bw / 2, 0.0), (bw / 2, 0.0), (0.0, 0.0), (0.0, bh / 2 + sh)])
        self.obs_dim = 8
        self.obs_names = ["bar_left_x", "bar_left_y", "bar_right_x", "bar_right_y",
                          "bar_center_x", "bar_center_y", "stem_tip_x", "stem_tip_y"]
        self.observation_space = pymunk_obs_space(self.obs_dim, self.workspace)

    def env_kwargs(self) -> dict:
        return {"scale": self.scale, "workspace": self.workspace, "pusher_radius": self.pusher_radius}

    # -- scene ------------------------------------------------------------------------------
    def _sample_pose(self, rng) -> np.ndarray:
        m = self.init_margin
        return np.array([rng.uniform(m, self.workspace - m), rng.uniform(m, self.workspace - m),
                         rng.uniform(-np.pi, np.pi)])

    def _build(self, rng) -> None:
        body = pymunk.Body()
        x, y, th = self._sample_pose(rng)
        body.position = (x, y)
        body.angle = th
        bar = pymunk.Poly(body, self._bar)
        stem = pymunk.Poly(body, self._stem)
        area_bar, area_stem = BAR[0] * BAR[1], STEM[0] * STEM[1]
        for shape, area in ((bar, area_bar), (stem, area_stem)):
            shape.mass = area / (area_bar + area_stem)  # total mass 1, uniform density
            shape.friction = 0.5
            shape.elasticity = 0.0
        self.space.add(body, bar, stem)
        self._add_ground_friction(body)
        self.body = body
        self.bodies = [body]

    def keypoints_of_pose(self, pose) -> np.ndarray:
        """The 8-vector of keypoints of pose(s) ``(x, y, angle)`` (shape (..., 3) -> (..., 8))."""
        pose = np.asarray(pose, dtype=np.float64)
        c, s = np.cos(pose[..., 2:3]), np.sin(pose[..., 2:3])
        kx, ky = self.local_keypoints[:, 0], self.local_keypoints[:, 1]
        wx = pose[..., 0:1] + c * kx - s * ky
        wy = pose[..., 1:2] + s * kx + c * ky
        return np.stack([wx, wy], axis=-1).reshape(*pose.shape[:-1], 8)

    def pose_of_keypoints(self, kp) -> np.ndarray:
        """Least-squares rigid pose ``(x, y, angle)`` of keypoints (shape (..., 8) -> (..., 3))."""
        kp = np.asarray(kp, dtype=np.float64).reshape(*np.shape(kp)[:-1], 4, 2)
        loc = self.local_keypoints
        mc = kp.mean(axis=-2)
        lc = loc.mean(axis=0)
        p, q = kp - mc[..., None, :], loc - lc
        # 2-D Procrustes: the angle maximising sum <R q_i, p_i>
        num = np.sum(q[:, 0] * p[..., 1] - q[:, 1] * p[..., 0], axis=-1)
        den = np.sum(q[:, 0] * p[..., 0] + q[:, 1] * p[..., 1], axis=-1)
        th = np.arctan2(num, den)
        c, s = np.cos(th), np.sin(th)
        tx = mc[..., 0] - (c * lc[0] - s * lc[1])
        ty = mc[..., 1] - (s * lc[0] + c * lc[1])
        return np.stack([tx, ty, th], axis=-1)

    def _observe(self) -> np.ndarray:
        b = self.body
        return self.keypoints_of_pose([b.position.x, b.position.y, b.angle])

    @property
    def pose(self) -> np.ndarray:
        """The T's current pose ``(x, y, angle)`` of its bar centre."""
        return np.array([self.body.position.x, self.body.position.y, self.body.angle])

    def set_pose(self, pose) -> np.ndarray:
        """Place the T at ``(x, y, angle)`` at rest; returns the new observation."""
        if self.space is None:
            raise RuntimeError("push_t: call reset() before set_pose()")
        x, y, th = (float(v) for v in pose)
        # angle first: pymunk rotates a body about its centre of gravity, which moves the origin
        self.body.angle = th
        self.body.position = (x, y)
        self.body.velocity, self.body.angular_velocity = (0.0, 0.0), 0.0
        self.space.reindex_shapes_for_body(self.body)
        return self._observe().astype(np.float32)

    def set_state(self, obs) -> np.ndarray:
        """Place the T at the pose fitted to keypoint observation ``obs``."""
        return self.set_pose(self.pose_of_keypoints(obs))

    def center_map(self):
        """``(C (2, 8), c0 (2,))`` with ``C @ obs + c0`` the mean of the four keypoints: a point
        on the stem axis 26.25 (times ``scale``) from the bar centre, within a unit of the T's
        centre of gravity, and linear in the observation (for linear MIP constraints)."""
        C = np.zeros((2, 8))
        C[0, 0::2] = 0.25
        C[1, 1::2] = 0.25
        return C, np.zeros(2)

    # -- task ------------------------------------------------------------------------------
    def sample_goal(self, rng) -> np.ndarray:
        """Keypoints of a random target pose (same distribution as initial poses)."""
        return self.keypoints_of_pose(self._sample_pose(rng))

    def sample_action(self, rng) -> np.ndarray:
        """A push aimed at a random point of the T from a random side (about nine in ten touch
        it), resampled when it would push the T towards the workspace's edge. With
        ``sample_region``, a push drawn from the planners' push region instead
        (:meth:`sample_region_push`)."""
        if self.sample_region is not None:
            return self.sample_region_push(rng)
        kp = self._observe().reshape(4, 2)
        center = np.array(self.body.local_to_world(self.body.center_of_gravity))

        def pick(rng):
            # aim at a random point between two random keypoints (inside the T)
            i, j = rng.integers(0, 4, size=2)
            phi = rng.uniform(-np.pi, np.pi)
            return kp[i] + rng.uniform() * (kp[j] - kp[i]), np.array([np.cos(phi), np.sin(phi)]), center

        return self._sample_push(rng, pick, margin=self.edge_margin)

    def sample_region_push(self, rng, tries: int = 20) -> np.ndarray:
        """A push uniform in the planners' push region ``sample_region`` (``radius``,
        ``max_push``, ``end_radius``: :class:`~nn2mip.control.region.PushRegion`'s bounds per
        coordinate around the keypoints' mean ``center_map``): the end uniform within
        ``end_radius`` of the centre, the start uniform where it is within ``radius`` of the
        centre and ``max_push`` of the end. Data drawn so cover exactly the pushes a planner
        may choose (random data aimed through the T mostly do not: their pushes end up to
        ~80 past the centre, the planners' within 25). Resampled while the push would move
        the centre closer than ``edge_margin`` to the workspace's edge."""
        reg = self.sample_region
        C, c0 = self.center_map()
        c = C @ self._observe().astype(np.float64) + c0
        lo_ws, hi_ws = self.edge_margin, self.workspace - self.edge_margin
        for _ in range(tries):
            end = c + rng.uniform(-1.0, 1.0, 2) * reg["end_radius"]
            lo = np.maximum(c - reg["radius"], end - reg["max_push"])
            hi = np.minimum(c + reg["radius"], end + reg["max_push"])
            start = rng.uniform(lo, hi)
            action = np.clip(np.concatenate([start, end]), 0.0, self.workspace)
            moved = c + (end - start)
            if np.all(moved >= lo_ws) and np.all(moved <= hi_ws):
                return action
        return action

    def metrics(self, obs, goal) -> dict:
        """Mean keypoint distance, position/angle error and success of ``obs`` (batched: (..., 8))."""
        obs, goal = np.asarray(obs, np.float64), np.asarray(goal, np.float64)
        d = np.linalg.norm((obs - goal).reshape(*np.broadcast_shapes(obs.shape, goal.shape)[:-1], 4, 2), axis=-1)
        dist = d.mean(axis=-1)
        po, pg = self.pose_of_keypoints(obs), self.pose_of_keypoints(goal)
        pos = np.linalg.norm(po[..., :2] - pg[..., :2], axis=-1)
        ang = np.abs(_wrap_angle(po[..., 2] - pg[..., 2]))
        out = {"distance": dist, "position_error": pos, "angle_error": ang,
               "success": dist < self.success_threshold}
        return {k: (v.item() if np.ndim(v) == 0 else v) for k, v in out.items()}

    # -- drawing -----------------------------------------------------------------------------
    def _t_polygons(self, pose):
        x, y, th = pose
        c, s = np.cos(th), np.sin(th)
        R = np.array([[c, -s], [s, c]])
        return [np.array(poly) @ R.T + (x, y) for poly in (self._bar, self._stem)]

    def _draw_goal(self, canvas) -> None:
        if self.goal is not None:
            for poly in self._t_polygons(self.pose_of_keypoints(self.goal)):
                canvas.polygon(poly, (120, 200, 120), alpha=0.5)

    def _draw(self, canvas) -> None:
        for poly in self._t_polygons(self.pose):
            canvas.polygon(poly, (230, 120, 160))
        for p in self._observe().reshape(4, 2):
            canvas.disc(p, 4.0, (90, 30, 60))


def pymunk_obs_space(obs_dim: int, workspace: float):
    """Observation space of positions: loose bounds (objects can be pushed past the workspace)."""
    import gymnasium as gym

    return gym.spaces.Box(-workspace, 2 * workspace, shape=(obs_dim,), dtype=np.float32)
