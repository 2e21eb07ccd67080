"""Obstacle constraints: the MIP's face disjunction is exact (fixed actions: feasible iff the
predicted points are outside; free actions: the plan never enters), the penalty is zero outside
and positive inside, and the MIP planner's plans stay clear under the model."""

import numpy as np
import pytest
import torch

import nn2mip
from nn2mip.control import MPPI, Cost, MIPPlanner
from nn2mip.control.obstacles import ObstacleConstraint
from nn2mip.control.rollout import predict
from nn2mip.envs.push_t_obstacles import box, convex_faces, penetration
from nn2mip.errors import MissingBoundsError, ShapeError

H = 2
BOX = box((0.0, 0.6), (0.5, 0.3), 0.3)  # a turned box in the middle of the reachable states


def point_model(seed=0, units=6):
    """A 2-D point pushed by a 2-D action: ``y' = y + u + 0.15 g(y, u)`` with ``g`` a random ReLU
    layer (the identity paths are ReLUs that stay active over the bounds: no binaries)."""
    gen = torch.Generator().manual_seed(seed)
    lin1, lin2 = torch.nn.Linear(4, 4 + units), torch.nn.Linear(4 + units, 2)
    with torch.no_grad():
        lin1.weight.zero_()
        lin1.bias.zero_()
        lin1.weight[:4, :4] = torch.eye(4)
        lin1.bias[:4] = 5.0  # x + 5 > 0 on the bounds below
        lin1.weight[4:] = torch.randn(units, 4, generator=gen)
        lin1.bias[4:] = 0.3 * torch.randn(units, generator=gen)
        lin2.weight.zero_()
        lin2.weight[0, 0] = lin2.weight[0, 2] = lin2.weight[1, 1] = lin2.weight[1, 3] = 1.0
        lin2.weight[:, 4:] = 0.15 * torch.randn(2, units, generator=gen)
        lin2.bias[:] = -10.0
    return torch.nn.Sequential(lin1, torch.nn.ReLU(), lin2).double().eval()


def constraint(margin=0.0, weight=1.0):
    return ObstacleConstraint([BOX], [(0, 1)], margin=margin, weight=weight, state_dim=2)


def test_faces_and_penetration_of_a_box():
    n, c = convex_faces(box((1.0, 2.0), (0.5, 0.25)))
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    # both orientations give the same faces
    n2, c2 = convex_faces(box((1.0, 2.0), (0.5, 0.25))[::-1])
    def key(n, c):
        return {tuple(np.round(np.r_[a, b], 9) + 0.0) for a, b in zip(n, c)}
    assert key(n, c) == key(n2, c2)
    verts = box((1.0, 2.0), (0.5, 0.25))
    assert penetration([1.0, 2.0], verts) == pytest.approx(0.25)  # the centre: a quarter to the long faces
    assert penetration([1.6, 2.0], verts) == 0.0
    assert penetration([1.6, 2.0], verts, margin=0.2) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="convex"):
        convex_faces([(0, 0), (2, 0), (1, 0.2), (2, 2), (0, 2)])


def test_penalty_is_zero_outside_and_positive_inside():
    con = constraint(margin=0.1, weight=3.0)
    inside = torch.tensor([[[9.0, 9.0], [0.0, 0.6], [0.05, 0.62]]], dtype=torch.float64)  # y_0 is never charged
    outside = torch.tensor([[[0.0, 0.6], [2.0, 2.0], [-1.5, 0.6]]], dtype=torch.float64)
    assert float(con.penalty(outside)[0]) == 0.0
    p = float(con.penalty(inside)[0])
    depth = penetration(np.array([[0.0, 0.6], [0.05, 0.62]]), BOX, 0.1).sum()
    assert p > 0 and p == pytest.approx(3.0 * depth)
    # differentiable, pointing out of the obstacle
    x = inside.clone().requires_grad_(True)
    con.penalty(x).sum().backward()
    assert x.grad[0, 1].abs().sum() > 0 and x.grad[0, 0].abs().sum() == 0
    # in the cost, on top of the distance
    cost = Cost("l1", constraints=(con,))
    goal = np.zeros(2)
    assert float(cost.torch(inside, goal)[0] - Cost("l1").torch(inside, goal)[0]) == pytest.approx(p)
    assert float(cost.torch(outside, goal)[0]) == float(Cost("l1").torch(outside, goal)[0])


def _program(model, y0, con):
    prog = nn2mip.compile(model, horizon=H, state_dim=2, action_dim=2, state_bounds=(-3.0, 3.0),
                          action_bounds=(-1.0, 1.0), initial=np.asarray(y0, float))
    counts = []
    prog.add_constraint_builder(lambda p: counts.append(con.add_to_mip(p.model, p.states, p.state_bounds_per_step)))
    return prog, counts


@pytest.mark.parametrize("margin", [0.0, 0.15])
def test_fixed_actions_feasible_iff_points_outside(margin):
    model, con = point_model(), constraint(margin)
    rng = np.random.default_rng(0)
    y0 = np.array([0.0, -0.5])
    seen = {True: 0, False: 0}
    for _ in range(60):
        acts = rng.uniform(-1, 1, (H, 2))
        traj = predict(model, y0[None], np.zeros((0, 2)), acts)
        depth = con.violation(traj).max()
        # keep the cases clear of the boundary by more than the solver's tolerances
        slack = min(np.abs(np.concatenate([c + margin - traj[1:] @ n.T for n, c in con.faces], 1)).min(), 1.0)
        if slack < 1e-4 or np.abs(traj).max() > 3.0 - 1e-4:  # the program also bounds the states: not asked here
            continue
        prog, counts = _program(model, y0, con)
        prog.fix_actions(acts)
        sol = prog.solve(time_limit=20)
        outside = depth == 0.0
        assert (sol.status == "optimal" or sol.status == "feasible") == outside, (acts, depth, sol.status)
        if outside:
            assert np.allclose(sol.states, traj, atol=1e-5)
        seen[outside] += 1
        if min(seen.values()) >= 4 and sum(seen.values()) >= 12:
            break
    assert min(seen.values()) >= 4, seen  # both answers were exercised


def test_free_actions_the_plan_never_enters_and_binaries_follow_the_bounds():
    model, con = point_model(), constraint(0.05)
    y0, goal = np.array([0.0, -0.3]), np.array([0.0, 1.5])  # straight through the box
    prog, counts = _program(model, y0, con)
    prog.minimize_distance(goal, norm="l1", step_weights=1.0, terminal_weight=1.0)
    sol = prog.solve(time_limit=30)
    assert sol.status == "optimal"
    traj = predict(model, y0[None], np.zeros((0, 2)), sol.actions)
    assert np.allclose(traj, sol.states, atol=1e-5)
    assert con.violation(traj).max() <= 1e-6
    assert counts[-1]["binaries"] > 0
    # without the obstacle the optimum passes through it: the constraint is active
    free = nn2mip.compile(model, horizon=H, state_dim=2, action_dim=2, state_bounds=(-3.0, 3.0),
                          action_bounds=(-1.0, 1.0), initial=y0)
    free.minimize_distance(goal, norm="l1", step_weights=1.0, terminal_weight=1.0)
    fsol = free.solve(time_limit=30)
    assert con.violation(predict(model, y0[None], np.zeros((0, 2)), fsol.actions)).max() > 0
    assert fsol.objective < sol.objective - 1e-6
    # an obstacle out of reach of the bounds writes no row
    far = ObstacleConstraint([box((2.8, 2.8), (0.1, 0.1))], [(0, 1)], state_dim=2)
    prog2, counts2 = _program(model, y0, far)
    assert counts2[-1]["rows"] == 0 and counts2[-1]["clear"] == H


def test_a_start_inside_may_stay_as_deep_but_not_go_deeper():
    model, con = point_model(), constraint(0.05)
    n, c = con.faces[0]
    y0 = BOX.mean(0) + 0.2 * n[np.argmin(c - BOX.mean(0) @ n.T)]  # inside, 0.1 from the nearest face
    d0 = con.depths(y0).max()
    assert d0 > 0.1
    goal = BOX.mean(0)  # the goal lies deeper inside
    prog, counts = _program(model, y0, con)
    prog.minimize_distance(goal, norm="l1", step_weights=1.0, terminal_weight=1.0)
    sol = prog.solve(time_limit=30)
    assert sol.status == "optimal"
    traj = predict(model, y0[None], np.zeros((0, 2)), sol.actions)
    assert con.violation(traj) <= 1e-6 and con.depths(traj[1:]).max() <= d0 + 1e-6
    assert con.depths(traj[1:]).max() > d0 - 0.05  # it does go as deep as it may: the constraint binds
    # the plain rule (from_start=False) asks the impossible of a point that cannot leave at once
    plain = ObstacleConstraint([BOX], [(0, 1)], margin=5.0, state_dim=2, from_start=False)
    prog2, counts2 = _program(model, y0, plain)
    assert prog2.solve(time_limit=30).status == "infeasible" and counts2[-1]["infeasible"] > 0


def test_mip_planner_plans_clear_of_the_obstacle_where_mppi_with_no_penalty_does_not():
    model, con = point_model(), constraint(0.05, weight=100.0)
    y0, goal = np.array([0.0, -0.3]), np.array([0.0, 1.5])
    hist = (y0[None], np.zeros((0, 2)))
    kw = dict(horizon=H, state_dim=2, action_dim=2, action_low=-1.0, action_high=1.0)
    p = MIPPlanner(model, state_bounds=(-3.0, 3.0), cost=Cost("l1", constraints=(con,)), gap=0.0,
                   time_limit=30.0, **kw)
    plan = p.plan(hist, goal)
    assert con.violation(predict(model, *hist, plan)).max() <= 1e-6
    assert p.last_stats["constraint_binaries"] > 0
    # the same sampler with and without the penalty
    blind = MPPI(model, cost=Cost("l1"), samples=400, iterations=4, seed=0, **kw).plan(hist, goal)
    assert con.violation(predict(model, *hist, blind)).max() > 0
    pen = MPPI(model, cost=Cost("l1", constraints=(con,)), samples=400, iterations=4, seed=0, **kw).plan(hist, goal)
    assert con.violation(predict(model, *hist, pen)).max() <= 1e-6


def test_action_points_keep_the_pusher_path_clear():
    model = point_model()
    # the action's own point (u0, u1) must stay 0.1 outside a box around the origin of the action space
    con = ObstacleConstraint([box((0.0, 0.0), (0.3, 0.3))], [(0, 1)], state_dim=2, margin=0.0,
                             action_points=np.eye(2)[None], action_margin=0.1)
    far = box((2.9, -2.9), (0.05, 0.05))  # the states' obstacle, out of reach
    con.set_polygons([box((0.0, 0.0), (0.3, 0.3)), far])
    y0 = np.array([-2.0, 2.0])
    s = torch.as_tensor(np.stack([y0, y0, y0])[None])
    inside, outside = torch.tensor([[[0.1, 0.0], [0.9, 0.9]]]), torch.tensor([[[0.5, 0.0], [0.9, 0.9]]])
    assert float(con.penalty(s, inside.double())[0]) == pytest.approx(0.3)  # 0.4 - 0.1 deep on one face
    assert float(con.penalty(s, outside.double())[0]) == 0.0
    with pytest.raises(ShapeError, match="actions"):
        con.penalty(s)
    for acts, ok in ((inside[0].numpy(), False), (outside[0].numpy(), True)):
        prog = nn2mip.compile(model, horizon=H, state_dim=2, action_dim=2, state_bounds=(-3.0, 3.0),
                              action_bounds=(-1.0, 1.0), initial=y0)
        prog.add_constraint_builder(lambda p: con.add_to_mip(p.model, p.states, p.state_bounds_per_step,
                                                             p.actions, (-np.ones(2), np.ones(2))))
        prog.fix_actions(acts)
        assert (prog.solve(time_limit=20).status == "optimal") == ok


def test_max_step_bounds_each_move_in_the_mip_and_the_penalty():
    model = point_model()
    y0, goal = np.array([0.0, -2.0]), np.array([0.0, 2.5])
    con = ObstacleConstraint([box((2.5, -2.5), (0.1, 0.1))], [(0, 1)], state_dim=2, max_step=0.5, weight=2.0)
    prog, counts = _program(model, y0, con)
    prog.minimize_distance(goal, norm="l1", step_weights=1.0, terminal_weight=1.0)
    sol = prog.solve(time_limit=30)
    traj = predict(model, y0[None], np.zeros((0, 2)), sol.actions)
    assert sol.status == "optimal" and np.abs(np.diff(traj, axis=0)).max() <= 0.5 + 1e-6
    assert con.violation(traj) <= 1e-6
    assert np.abs(np.diff(traj, axis=0)).max() >= 0.5 - 1e-4  # the goal is far: the bound binds
    far = torch.tensor([[[0.0, 0.0], [0.0, 0.8], [0.0, 0.9]]], dtype=torch.float64)
    assert float(con.penalty(far)[0]) == pytest.approx(2.0 * 0.3) and con.violation(far.numpy())[0] == pytest.approx(0.3)


def test_bad_inputs_are_clear_errors():
    with pytest.raises(ShapeError, match="state_dim"):
        ObstacleConstraint([BOX], [(0, 1)])
    with pytest.raises(ShapeError, match="maps"):
        ObstacleConstraint([BOX], np.zeros((3, 4)))
    with pytest.raises(MissingBoundsError):
        constraint().add_to_mip(None, np.zeros((2, 2), dtype=object), None)


def test_the_warm_start_that_meets_the_constraint_wins_over_a_cheaper_one_that_breaks_it():
    """The MIP's warm start: a sampler plan that is cheaper (no penalty here) but runs through the
    obstacle loses to the shifted previous plan that keeps clear, so the solver starts from an
    incumbent; with no solution from the solver that plan is returned instead of an error."""
    model = point_model()
    con = constraint(0.05, weight=0.0)  # the sampler does not see the obstacle at all
    y0, goal = np.array([0.0, -0.3]), np.array([0.0, 1.5])
    hist = (y0[None], np.zeros((0, 2)))
    through = np.array([[0.0, 0.9], [0.0, 0.9]])  # straight up, through the box
    around = np.array([[1.0, 0.3], [1.0, 0.3]])  # off to the side, clear

    class Fixed:  # a warm-start planner that always proposes the straight plan
        def plan(self, history, goal):
            return through.copy()

        def reset(self):
            pass

    kw = dict(horizon=H, state_dim=2, action_dim=2, action_low=-1.0, action_high=1.0)
    p = MIPPlanner(model, state_bounds=(-3.0, 3.0), cost=Cost("l1", constraints=(con,)), gap=0.0,
                   time_limit=30.0, warm_planner=Fixed(), **kw)
    assert con.violation(predict(model, *hist, through)) > 0.05  # the preconditions: through breaks it,
    assert con.violation(predict(model, *hist, around)) == 0.0  # around keeps clear
    from nn2mip.control.rollout import evaluate
    costs = evaluate(model, *hist, np.stack([through, around]), p.cost, goal)
    assert costs[0] < costs[1]  # ... and through is the cheaper under the (penalty-free) cost
    p.previous = np.array([[0.0, 0.0], [1.0, 0.3]])  # shifted: `around`

    class NoSolution:
        status, actions, objective, best_bound, gap, seconds, message = "no_solution", None, None, None, None, 0.1, ""

    p.program.solve = lambda **kw: NoSolution()
    plan = p.plan(hist, goal)
    st = p.last_stats
    assert st["warm_start"] == "shift" and st["warm_feasible"] is True and st["plan_source"] == "warm_start"
    np.testing.assert_allclose(plan, around)
    # with only the breaking plan on offer there is no feasible warm start: a clear error, not that plan
    p.previous = None
    with pytest.raises(Exception, match="no feasible warm start"):
        p.plan(hist, goal)
    assert p.last_stats["warm_start"] == "mppi" and p.last_stats["warm_feasible"] is False
