"""Sound bounds of obstacle constraints and the push region over boxes of plans, for branch and bound.

:class:`~nn2mip.control.bab.BaBPlanner` bounds the goal cost of a box of plans from the state
forms of the unrolled model (:mod:`nn2mip.control.bab_bounds`). This module adds, for the same
forms, what the cost's ``constraints`` (:class:`~nn2mip.control.obstacles.ObstacleConstraint`)
and a push region (:class:`~nn2mip.control.region.PushRegion`) contribute:

* **one linear row** ``r = a . y_t + b . u_t + c`` (a face's slack, a region row) is bounded
  below over a box by the better of (i) its coefficients on the state's forms, positive ones on
  the lower form and negative ones on the upper, concretised over the box, and (ii) the same
  with the state's interval; the action part is exact (the actions are the free variables);
* **the depth of a point in a grown obstacle** is ``max(0, min_k s_k)`` with ``s_k = c_k +
  margin - n_k . p`` the slack of face ``k``; ``min_k s_k >= min_k lower(s_k)``, so the depth
  is at least ``max(0, min_k lower(s_k))``: positive exactly when the box proves that every
  plan in it puts the point inside (each face's slack stays positive). A min of faces has no
  useful linear under-estimator, so this term is a constant per box (like the cost's interval
  terms). With ``from_start`` the excess over the (known) depth at ``y_0`` is bounded the same
  way. Action points are exact linear maps of the actions; ``max_step`` rows bound
  ``|y_t - y_{t-1}|`` through the forms of the difference (the two steps share free variables).
* **the penalty** ``weight * (sum of the excesses)`` (what the samplers minimise) is at least
  ``weight *`` the sum of these lower bounds; **the violation** (the largest excess, as
  :meth:`ObstacleConstraint.violation`) at least their maximum;
* **the push region**: ``|start - centre(y_t)| <= radius`` etc., rows linear in ``(y_t, u_t)``;
  the largest row excess is bounded below the same way. :meth:`ConstraintBounds.tighten`
  shrinks the root box to the actions the region allows at the states the box can reach
  (``u_0`` at the known ``y_0`` exactly; ``u_t`` at ``y_t``'s interval over the box so far, a
  few passes): every plan in the region stays inside.

* **the sorting region** (:class:`~nn2mip.control.sorting_region.SortingRegion`: the push goes at
  *one* of N objects, a union of per-object boxes): a subdomain carries per step an object choice
  ``k_t`` (``-1``: undecided). Object ``k``'s rows (``|start - c_k| <= radius``, ``|end - c_k| <=
  end_radius``, ``c_k`` entries ``2k, 2k+1`` of ``y_t``) are bounded like the push region's; the
  union's violation is ``max(min_k v_k, v_push)`` (the ``max_push`` rows are the same for every
  object), so an undecided step is bounded by ``min_k`` of the objects' row bounds (sound: the
  min of lower bounds) and a decided step by its object's. :meth:`ConstraintBounds.shrink_choices`
  cuts each step's push to its object's box at ``c_k``'s interval (step 0: ``y_0``, exact), an
  undecided step to the hull of the N boxes.

Each bound is at most the true value for every plan in the box (float rounding aside: the
concretisations widen outward, sums of non-negative terms are widened by ``1e-9`` relative);
at a point box the state forms are exact and so are these bounds.
"""

from __future__ import annotations

import numpy as np
import torch

from nn2mip.control.bab_bounds import Forms, UnsupportedCostError, concretize

_OUTWARD = 1e-9


def check_constraints(constraints) -> None:
    """Refuse state constraints with no bound here (the obstacle constraint's interface is needed)."""
    from nn2mip.control.obstacles import ObstacleConstraint

    for con in constraints:
        if not isinstance(con, ObstacleConstraint):
            raise UnsupportedCostError(f"the branch-and-bound planner bounds ObstacleConstraint constraints only, got "
                                       f"{type(con).__name__}: add its bound in nn2mip.control.bab_constraints")


def row_lower(y: Forms, a: torch.Tensor, c: torch.Tensor, f_lo, f_hi, act=None) -> torch.Tensor:
    """Lower bounds ``(B, K)`` of rows ``a @ y + c`` (``a (K, S)``, ``c (K,)``) plus, with ``act =
    (b (K, A), start)``, ``b @ f[start:start + A]`` over the boxes ``(B, nf)``; ``y``: forms over ``nf``."""
    ap, an = a.clamp(min=0), a.clamp(max=0)
    A = y.Al @ ap.T + y.Au @ an.T  # (B, nf, K)
    cc = y.cl @ ap.T + y.cu @ an.T + c
    inter = y.l @ ap.T + y.u @ an.T + c
    if act is not None:
        b, start = act
        A = A.clone()
        A[:, start:start + b.shape[1], :] += b.T
        lo, hi = f_lo[:, start:start + b.shape[1]], f_hi[:, start:start + b.shape[1]]
        inter = inter + lo @ b.clamp(min=0).T + hi @ b.clamp(max=0).T
    return torch.maximum(concretize(A, cc, f_lo, f_hi, upper=False), inter)


def _widen(v: torch.Tensor) -> torch.Tensor:
    return v - _OUTWARD * (1.0 + v.abs())


class ConstraintBounds:
    """Lower bounds of the constraints' penalty and violation and of the push region's violation
    over boxes of plans (module doc), for one planning contract.

    Args:
        constraints: the cost's :class:`~nn2mip.control.obstacles.ObstacleConstraint` tuple.
        region: a :class:`~nn2mip.control.region.PushRegion` or None.
        horizon, state_dim, action_dim: the contract.
    """

    def __init__(self, constraints=(), region=None, *, horizon: int, state_dim: int, action_dim: int):
        check_constraints(constraints)
        from nn2mip.control.region import PushRegion
        from nn2mip.control.sorting_region import SortingRegion

        if region is not None and type(region) not in (PushRegion, SortingRegion):
            raise UnsupportedCostError(f"the branch-and-bound planner bounds a PushRegion or a SortingRegion only, "
                                       f"got {type(region).__name__}: add its rows in nn2mip.control.bab_constraints")
        self.constraints, self.region = tuple(constraints), region
        self.sorting = type(region) is SortingRegion
        self.H, self.S, self.A = int(horizon), int(state_dim), int(action_dim)
        if region is not None and (region.C.shape[1] != self.S or max(region.start + region.end) >= self.A):
            raise UnsupportedCostError(f"the push region maps a state of {region.C.shape[1]} entries and actions "
                                       f"{region.start}, {region.end}; the planner has state_dim={self.S}, "
                                       f"action_dim={self.A}")

    @property
    def active(self) -> bool:
        return bool(self.constraints) or self.region is not None

    @property
    def choices(self) -> int:
        """Objects a push may go at (the sorting region's N), 0 without a union to branch on."""
        return self.region.n_objects if self.sorting else 0

    # ---- rows --------------------------------------------------------------------------------
    @staticmethod
    def _face_rows(con, maps, margin, d0, dt, dev):
        """``(a (R, n), c (R,), groups (O*J, K))``: the slack rows ``c_k + margin - n_k M_j x`` of every
        obstacle ``o``, point ``j`` and face ``k`` (each group one (o, j) pair, padded with a row that
        never binds); ``d0 (O, J)`` lowers each pair's margin (``from_start``)."""
        rows_a, rows_c, groups, base = [], [], [], 0
        kmax = max(len(c) for _, c in con.faces)
        for o, (n, c) in enumerate(con.faces):
            for j, M in enumerate(maps):
                a = -(n @ M)  # (K, n_x)
                cc = c + margin - (0.0 if d0 is None else d0[o, j])
                rows_a.append(a)
                rows_c.append(cc)
                idx = list(range(base, base + len(c)))
                groups.append(idx + [idx[-1]] * (kmax - len(c)))  # repeat a row: the min is unchanged
                base += len(c)
        t = lambda x: torch.as_tensor(np.concatenate(x), dtype=dt, device=dev)  # noqa: E731
        return t(rows_a), t(rows_c), torch.as_tensor(groups, device=dev)

    def _region_rows(self, dt, dev):
        """``(a (R, S), b (R, A), c (R,))``: the region as rows ``a . y + b . u + c <= 0``."""
        r = self.region
        A_, B_, C_ = [], [], []

        def row(a, b, c):
            A_.append(a)
            B_.append(b)
            C_.append(c)

        zs = np.zeros(self.S)
        for j, (si, ei) in enumerate(zip(r.start, r.end)):
            es, ee = np.zeros(self.A), np.zeros(self.A)
            es[si], ee[ei] = 1.0, 1.0
            cj, c0 = r.C[j], r.c0[j]
            row(-cj, es, -c0 - r.radius[j])  # start - centre <= radius
            row(cj, -es, c0 - r.radius[j])
            if r.max_push is not None:
                row(zs, ee - es, -r.max_push[j])
                row(zs, es - ee, -r.max_push[j])
            if r.end_radius is not None:
                row(-cj, ee, -c0 - r.end_radius[j])
                row(cj, -ee, c0 - r.end_radius[j])
        t = lambda x: torch.as_tensor(np.array(x, float), dtype=dt, device=dev)  # noqa: E731
        return t(A_), t(B_), t(C_)

    def _sorting_rows(self, dt, dev):
        """``(a (N*8, S), b (N*8, A), c (N*8,))`` object ``k``'s rows ``8k .. 8k+7`` (start and end
        near ``c_k``) and ``(a, b, c)`` of the ``max_push`` rows (None without it), all ``<= 0``."""
        r = self.region
        A_, B_, C_ = [], [], []
        for k in range(r.n_objects):
            for j in range(2):
                ck = np.zeros(self.S)
                ck[2 * k + j] = 1.0
                for idx, rad in ((r.start[j], r.radius[j]), (r.end[j], r.end_radius[j])):
                    e = np.zeros(self.A)
                    e[idx] = 1.0
                    A_ += [-ck, ck]
                    B_ += [e, -e]
                    C_ += [-rad, -rad]
        t = lambda x: torch.as_tensor(np.array(x, float), dtype=dt, device=dev)  # noqa: E731
        push = None
        if r.max_push is not None:
            P_b, P_c = [], []
            for j in range(2):
                d = np.zeros(self.A)
                d[r.end[j]], d[r.start[j]] = 1.0, -1.0
                P_b += [d, -d]
                P_c += [-r.max_push[j], -r.max_push[j]]
            push = (t(np.zeros((len(P_c), self.S))), t(P_b), t(P_c))
        return (t(A_), t(B_), t(C_)), push

    def _sorting_lower(self, states, start, f_lo, f_hi, choice):
        """The sorting region's violation bound ``(B,)`` (module doc); ``choice (B, H)``: each
        step's object, -1 undecided (None: all undecided)."""
        b = f_lo.shape[0]
        n = self.region.n_objects
        (a, bb, c), push = self._sorting_rows(f_lo.dtype, f_lo.device)
        reg = f_lo.new_zeros(b)
        for t in range(f_lo.shape[1] // self.A):
            y = start if t == 0 else states[t - 1]
            per = row_lower(y, a, c, f_lo, f_hi, act=(bb, t * self.A)).reshape(b, n, -1).amax(-1)  # (B, N)
            v = per.amin(1)
            if choice is not None:
                k = choice[:, t]
                v = torch.where(k >= 0, per.gather(1, k.clamp(min=0)[:, None])[:, 0], v)
            if push is not None:
                v = torch.maximum(v, row_lower(y, push[0], push[2], f_lo, f_hi, act=(push[1], t * self.A)).amax(1))
            reg = torch.maximum(reg, v)
        return reg

    # ---- bounds ------------------------------------------------------------------------------
    def lower(self, states: list[Forms], y0, f_lo: torch.Tensor, f_hi: torch.Tensor, choice=None) -> dict:
        """Lower bounds over the boxes ``(B, nf)`` from the forms of ``y_1 .. y_H`` and the known
        ``y_0``: ``penalty`` ``(B,)`` (the cost's constraint penalty, summed over constraints),
        ``violation`` ``(B,)`` (the largest excess of any constraint) and ``region`` ``(B,)``
        (the largest region row excess; 0 without a region). ``choice (B, H)``: the sorting
        region's object per step and box (-1 or None: undecided; module doc)."""
        b, nf = f_lo.shape
        dt, dev = f_lo.dtype, f_lo.device
        y0 = torch.as_tensor(np.asarray(y0, float).reshape(-1), dtype=dt, device=dev)
        zero = f_lo.new_zeros(b)
        pen, viol, reg = zero.clone(), zero.clone(), zero.clone()
        start = Forms.constant(y0.expand(b, -1), nf)
        for con in self.constraints:
            total = zero.clone()
            d0 = np.asarray(con.depths(y0.cpu().numpy())) if con.from_start else None
            a, c, groups = self._face_rows(con, con.maps, con.margin, d0, dt, dev)
            for y in states:
                s = row_lower(y, a, c, f_lo, f_hi)  # (B, R)
                depth = s[:, groups].amin(-1).clamp(min=0.0)  # (B, O*J)
                total = total + depth.sum(1)
                viol = torch.maximum(viol, depth.amax(1))
            if con.max_step is not None:
                ms = torch.as_tensor(con.max_step, dtype=dt, device=dev)
                prev = start
                for y in states:
                    lo = torch.maximum(concretize(y.Al - prev.Au, y.cl - prev.cu, f_lo, f_hi, upper=False), y.l - prev.u)
                    hi = torch.minimum(concretize(y.Au - prev.Al, y.cu - prev.cl, f_lo, f_hi, upper=True), y.u - prev.l)
                    ex = (torch.maximum(lo, -hi) - ms).clamp(min=0.0)
                    total = total + ex.sum(1)
                    viol = torch.maximum(viol, ex.amax(1))
                    prev = y
            if con.action_maps is not None:
                a, c, groups = self._face_rows(con, con.action_maps, con.action_margin, None, dt, dev)
                none = Forms.constant(f_lo.new_zeros((b, 1)), nf)  # the rows act on u_t only: no state part
                for t in range(nf // self.A):
                    s = row_lower(none, a.new_zeros((a.shape[0], 1)), c, f_lo, f_hi, act=(a, t * self.A))
                    depth = s[:, groups].amin(-1).clamp(min=0.0)
                    total = total + depth.sum(1)
                    viol = torch.maximum(viol, depth.amax(1))
            pen = pen + con.weight * total
        if self.sorting:
            reg = self._sorting_lower(states, start, f_lo, f_hi, choice)
        elif self.region is not None:
            a, bb, c = self._region_rows(dt, dev)
            for t in range(nf // self.A):
                y = start if t == 0 else states[t - 1]
                reg = torch.maximum(reg, row_lower(y, a, c, f_lo, f_hi, act=(bb, t * self.A)).amax(1))
        return {"penalty": _widen(pen).clamp(min=0.0), "violation": _widen(viol).clamp(min=0.0),
                "region": _widen(reg).clamp(min=0.0)}

    def tighten(self, unroll, y0, lo: torch.Tensor, hi: torch.Tensor, passes: int = 3):
        """The root box ``(1, nf)`` shrunk to the push region (module doc): ``unroll(lo, hi)`` gives
        the state forms over a box. ``u_0`` at the known ``y_0``; then ``passes`` times, every later
        ``u_t`` at ``y_t``'s interval over the box so far (each pass is sound: the box only shrinks;
        ``passes`` unrolls rather than one per step, which at H=20 took most of a 2 s budget; the sorting
        region: step 0 only). Returns ``(lo, hi)``; unchanged without a region."""
        r = self.region
        if r is None:
            return lo, hi
        if self.sorting:
            # step 0 only (the hull of the objects' boxes at y_0): the planner cuts every step after each
            # bound (shrink_choices on the bound's own forms), and on the sorting GNN three more unrolls
            # of the root took 0.7 s at H=5, most of a 1 s budget
            lo, hi, _ = self.shrink_choices(None, y0, lo, hi, None)
            return lo, hi
        lo, hi = lo.clone(), hi.clone()
        dt, dev = lo.dtype, lo.device
        C = torch.as_tensor(r.C, dtype=dt, device=dev)
        c0 = torch.as_tensor(r.c0, dtype=dt, device=dev)
        y0 = torch.as_tensor(np.asarray(y0, float).reshape(-1), dtype=dt, device=dev)
        centre0 = (C @ y0 + c0)[None]
        if not self._shrink(lo, hi, 0, centre0, centre0):
            return lo, hi
        for _ in range(passes if self.H > 1 else 0):
            forms = unroll(lo, hi)
            for t in range(1, self.H):
                # lower bounds of C y_t + c0 and of -(C y_t + c0)
                low = row_lower(forms[t - 1], torch.cat([C, -C]), torch.cat([c0, -c0]), lo, hi)
                if not self._shrink(lo, hi, t, low[:, :2], -low[:, 2:]):
                    return lo, hi
        return lo, hi

    def shrink_choices(self, states, y0, lo: torch.Tensor, hi: torch.Tensor, choice):
        """The boxes ``(B, nf)`` shrunk to the sorting region (module doc): each step's push to
        its object's box around ``c_k`` in ``[c_lo, c_hi]`` (step 0 at the known ``y_0``; step
        ``t >= 1`` at the interval of ``states[t - 1]``, the forms over these boxes, or only step 0
        with ``states=None``), an undecided step (``choice`` -1 or None) to the hull of the boxes
        that are not empty. Returns ``(lo, hi, ok (B,))``: ``ok`` False where a step has no push
        left (no plan of the box is in the region; its box is then left as it was)."""
        r = self.region
        dt, dev = lo.dtype, lo.device
        b, n = lo.shape[0], r.n_objects
        T = lambda x: torch.as_tensor(np.asarray(x, float), dtype=dt, device=dev)  # noqa: E731
        rad, erad = T(r.radius), T(r.end_radius)
        mp = None if r.max_push is None else T(r.max_push)
        y0 = T(np.asarray(y0, float).reshape(-1))
        new_lo, new_hi = lo.clone(), hi.clone()
        ok = torch.ones(b, dtype=torch.bool, device=dev)
        steps = 1 if states is None else lo.shape[1] // self.A
        for t in range(steps):
            if t == 0:
                c_lo = c_hi = y0.reshape(n, 2).expand(b, n, 2)
            else:
                c_lo, c_hi = states[t - 1].l.reshape(b, n, 2), states[t - 1].u.reshape(b, n, 2)
            off = t * self.A
            s_idx, e_idx = [off + i for i in r.start], [off + i for i in r.end]
            s_lo = torch.maximum(lo[:, None, s_idx], c_lo - rad)  # (B, N, 2)
            s_hi = torch.minimum(hi[:, None, s_idx], c_hi + rad)
            e_lo, e_hi = lo[:, None, e_idx], hi[:, None, e_idx]
            if mp is not None:
                e_lo, e_hi = torch.maximum(e_lo, s_lo - mp), torch.minimum(e_hi, s_hi + mp)
            e_lo, e_hi = torch.maximum(e_lo, c_lo - erad), torch.minimum(e_hi, c_hi + erad)
            live = ((s_lo <= s_hi) & (e_lo <= e_hi)).all(-1)  # (B, N): object k's box is not empty
            k = None if choice is None else choice[:, t]
            if k is not None:  # a decided step keeps its object only
                live = live & ((k[:, None] < 0) | (torch.arange(n, device=dev)[None] == k[:, None]))
            inf = torch.full_like(s_lo, np.inf)
            box = torch.cat([torch.where(live[..., None], s_lo, inf), torch.where(live[..., None], e_lo, inf)], -1)
            top = torch.cat([torch.where(live[..., None], s_hi, -inf), torch.where(live[..., None], e_hi, -inf)], -1)
            step_ok = live.any(1)
            idx = s_idx + e_idx
            new_lo[:, idx] = torch.where(step_ok[:, None], box.amin(1), lo[:, idx])
            new_hi[:, idx] = torch.where(step_ok[:, None], top.amax(1), hi[:, idx])
            ok = ok & step_ok
        return torch.where(ok[:, None], new_lo, lo), torch.where(ok[:, None], new_hi, hi), ok

    def _shrink(self, lo, hi, t: int, c_lo, c_hi) -> bool:
        """Shrink step ``t``'s push in ``lo, hi`` (in place) to the region around a centre in
        ``[c_lo, c_hi]``; False (nothing changed) when that leaves no push."""
        r = self.region
        dt, dev = lo.dtype, lo.device
        T = lambda x: torch.as_tensor(x, dtype=dt, device=dev)  # noqa: E731
        off = t * self.A
        s_idx, e_idx = [off + i for i in r.start], [off + i for i in r.end]
        s_lo = torch.maximum(lo[:, s_idx], c_lo - T(r.radius))
        s_hi = torch.minimum(hi[:, s_idx], c_hi + T(r.radius))
        e_lo, e_hi = lo[:, e_idx], hi[:, e_idx]
        if r.max_push is not None:
            e_lo, e_hi = torch.maximum(e_lo, s_lo - T(r.max_push)), torch.minimum(e_hi, s_hi + T(r.max_push))
        if r.end_radius is not None:
            e_lo, e_hi = torch.maximum(e_lo, c_lo - T(r.end_radius)), torch.minimum(e_hi, c_hi + T(r.end_radius))
        if bool((s_lo > s_hi).any() or (e_lo > e_hi).any()):
            return False  # no plan in the region: leave the box (the bounds then prune what they can)
        lo[:, s_idx], hi[:, s_idx], lo[:, e_idx], hi[:, e_idx] = s_lo, s_hi, e_lo, e_hi
        return True


def violations(constraints, traj: torch.Tensor, acts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(penalty (B,), violation (B,))`` of plans ``acts (B, H, A)`` with predicted ``traj (B, H+1, S)``:
    the summed weighted penalty and the largest excess over every constraint (torch,
    :meth:`~nn2mip.control.obstacles.ObstacleConstraint.penalty` and ``violation``)."""
    b = traj.shape[0]
    pen, viol = traj.new_zeros(b), traj.new_zeros(b)
    for con in constraints:
        pen = pen + con.penalty(traj, acts)
        v = con.excess(traj).flatten(1).amax(1)
        if con.max_step is not None:
            v = torch.maximum(v, con.step_excess(traj).flatten(1).amax(1))
        if con.action_maps is not None:
            v = torch.maximum(v, con.action_depths(acts).flatten(1).amax(1))
        viol = torch.maximum(viol, v)
    return pen, viol
