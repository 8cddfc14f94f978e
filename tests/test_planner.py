"""The shortest-path reference against hand-computed lengths."""

import math

import numpy as np
import pytest

from qoselm_mj.world.geometry import BoxSet
from qoselm_mj.world.planner import plan, shortest_path
from qoselm_mj.world.scenario import load_scenario

BIG = (-20.0, -20.0, 20.0, 20.0)


def _tangent_and_arc(p, c, r, arc_end_angle, upper=True):
    """Tangent length from p to the circle (c, r) and the arc from the tangent point to
    the point of the circle at `arc_end_angle` (wrapping over the top when upper)."""
    v = np.asarray(p, float) - np.asarray(c, float)
    d = math.hypot(*v)
    t = math.sqrt(d * d - r * r)
    a = math.atan2(v[1], v[0])
    cands = [a + math.acos(r / d), a - math.acos(r / d)]
    pts = [np.asarray(c) + r * np.array([math.cos(x), math.sin(x)]) for x in cands]
    at = cands[int(np.argmax([q[1] for q in pts]))] if upper else cands[int(np.argmin([q[1] for q in pts]))]
    arc = r * ((at - arc_end_angle) % (2 * math.pi))
    return t, arc


def test_free_straight_line():
    res = plan(BIG, [], (0, 0), (3, 4), 1e-9, 0.2)
    assert res.length == pytest.approx(5.0, abs=1e-6)
    assert len(res.waypoints) == 2


def test_goal_radius_is_subtracted_on_the_final_segment():
    res = plan(BIG, [], (0, 0), (3, 4), 0.5, 0.2)
    assert res.length == pytest.approx(4.5, abs=1e-9)
    assert np.hypot(*(res.waypoints[-1] - np.array([3, 4]))) == pytest.approx(0.5)


def test_start_inside_goal_is_zero():
    assert plan(BIG, [], (0, 0), (0.1, 0), 0.3, 0.2).length == 0.0


@pytest.mark.parametrize("r", [0.1, 0.2, 0.5])
def test_square_between_start_and_goal(r):
    # Square of half-size 1 at the origin, start and goal at (-3, 0) and (3, 0).  The
    # shortest path: tangent to the rounded top-left corner, an arc, the top side (2 m),
    # an arc and a tangent down to the goal.
    res = plan(BIG, [((0, 0), (1, 1), 0.0)], (-3, 0), (3, 0), 1e-9, r)
    t, arc = _tangent_and_arc((-3, 0), (-1, 1), r, math.pi / 2)
    exact = 2 * (t + arc) + 2.0
    assert res.length == pytest.approx(exact, rel=5e-3)
    assert res.length >= exact - 1e-9  # circumscribed corners: never shorter than exact


def test_diamond_between_start_and_goal():
    res = plan(BIG, [((0, 0), (1, 1), math.pi / 4)], (-3, 0), (3, 0), 1e-9, 0.2)
    t, arc = _tangent_and_arc((-3, 0), (0, math.sqrt(2)), 0.2, math.pi / 2)
    exact = 2 * (t + arc)
    assert res.length == pytest.approx(exact, rel=5e-3)


def test_large_inflation_is_within_half_a_percent():
    # A big radius makes the rounded corner dominate the path: the worst case for the
    # polygonal approximation.
    res = plan(BIG, [((0, 0), (0.01, 0.01), 0.0)], (-3, 0), (3, 0), 1e-9, 1.5)
    t, arc = _tangent_and_arc((-3, 0), (0, 0), 1.5, math.pi / 2)
    exact = 2 * (t + arc)
    assert res.length == pytest.approx(exact, rel=5e-3)


def test_gap_too_narrow_is_unreachable_and_wide_enough_is_reachable():
    # A wall across the arena (x = 0) with a 0.5 m gap around y = 0: a disc of radius 0.2
    # (0.4 m wide) passes, one of radius 0.3 does not.
    bounds = (-10, -10, 10, 10)
    wall = [((0, 5.25), (0.1, 5.0), 0.0), ((0, -5.25), (0.1, 5.0), 0.0)]
    through = plan(bounds, wall, (-5, 0), (5, 0), 0.3, 0.2)
    assert through is not None and through.length == pytest.approx(9.7, abs=1e-6)
    assert plan(bounds, wall, (-5, 0), (5, 0), 0.3, 0.3) is None


def test_enclosed_goal_is_unreachable():
    ring = [((0, 2), (2.2, 0.1), 0), ((0, -2), (2.2, 0.1), 0), ((2, 0), (0.1, 2.2), 0),
            ((-2, 0), (0.1, 2.2), 0)]
    assert plan(BIG, ring, (-5, -5), (0, 0), 0.3, 0.2) is None


def test_overlapping_boxes_are_walked_around():
    # Two overlapping boxes form an L; the path must not cut through their union.
    boxes = [((0, 0), (1, 0.3), 0.0), ((0.7, 0.8), (0.3, 1.0), 0.0)]
    res = plan(BIG, boxes, (-2, 0.5), (2.5, 0.5), 0.01, 0.15)
    bs = BoxSet([b[0] for b in boxes], [b[1] for b in boxes], [b[2] for b in boxes])
    pts = np.concatenate([np.linspace(a, b, 50) for a, b in zip(res.waypoints[:-1], res.waypoints[1:])])
    assert min(bs.distance(p) for p in pts) >= 0.15 - 1e-6
    assert res.length > 4.5


@pytest.mark.parametrize("name", ["paper_fig7", "paper_pso10", "paper_pso14"])
def test_shipped_paths_keep_the_disc_clear(name):
    sc = load_scenario(name)
    res = shortest_path(sc)
    assert res is not None and res.length > 0
    bs = sc.box_set()
    pts = np.concatenate([np.linspace(a, b, 200) for a, b in zip(res.waypoints[:-1], res.waypoints[1:])])
    assert min(bs.distance(p) for p in pts) >= sc.plan_radius - 1e-6
    # No shorter than the straight line, and not absurdly longer.
    straight = math.hypot(sc.goal[0] - sc.start[0], sc.goal[1] - sc.start[1]) - sc.goal_radius
    assert straight - 1e-9 <= res.length < 1.5 * straight


def test_goal_disc_entered_from_its_near_side():
    # A wall just below a large goal disc: the centre is reached around the wall, but the
    # disc itself is entered straight from above, 10 - 2 - 1.5 = 6.5 m from the start.
    res = plan((0, 0, 20, 12), [((10, 2.4), (3, 0.1), 0.0)], (10, 10), (10, 2), 1.5, 0.2)
    assert res.length == pytest.approx(6.5, abs=1e-9)
    assert np.hypot(*(res.waypoints[-1] - np.array([10, 2]))) == pytest.approx(1.5)


def test_goal_distance_field_is_the_shortest_path_length():
    from qoselm_mj.world.planner import DistanceField, shortest_path

    sc = load_scenario("hand_u_trap")
    field = DistanceField(sc)
    ref = shortest_path(sc, radius=field.radius).length
    assert field(*sc.start[:2]) == pytest.approx(ref, rel=1e-9)
    # Inside the cavity the way to the goal runs back out: longer than the straight line.
    x, y = 5.5, 5.0
    straight = np.hypot(sc.goal[0] - x, sc.goal[1] - y) - sc.goal_radius
    assert field(x, y) > straight + 2.0
    # Bilinear reads of the grid stay within a few cm of the exact value on the path.
    path = shortest_path(sc, radius=field.radius).waypoints
    pts = path[0] + np.linspace(0, 1, 20)[:, None] * (path[1] - path[0])
    exact = field.exact(pts)
    read = np.array([field(*p) for p in pts])
    assert np.all(np.abs(read - exact) < 0.05)
    assert np.all(np.diff(exact) < 0)  # along the path the distance only falls


def test_a_gap_between_a_box_and_the_floor_edge_narrower_than_the_robot_is_closed():
    # A wall from y = 2.1 to 9.5 on a 10 x 10 floor: above it 0.5 m to the floor's edge,
    # less than the disc's 0.6 m.  The grown wall's top corners (y about 9.8) lie on the
    # floor but within the radius of its edge: no path may bend there, so it goes below.
    bounds, r = (0.0, 0.0, 10.0, 10.0), 0.3
    res = plan(bounds, [((5.0, 5.8), (0.3, 3.7), 0.0)], (3.0, 8.0), (7.0, 8.0), 1e-9, r)
    assert res is not None
    x, y = res.waypoints.T
    assert np.all((x >= r - 1e-6) & (x <= 10 - r + 1e-6) & (y >= r - 1e-6)
                  & (y <= 10 - r + 1e-6))
    assert y.min() < 2.1 and res.length > 2 * (8.0 - 2.1)  # round the bottom end


def test_a_goal_inside_a_grown_box_is_unreachable():
    # The goal (5.65, 5) is 0.15 m off the box's side: closer than the disc's radius, so
    # the robot's centre can never be there, although the goal disc's far edge (5.85, 5)
    # is in free space and visible from the start.
    box = [((5.0, 5.0), (0.5, 0.5), 0.0)]
    assert plan(BIG, box, (9.0, 5.0), (5.65, 5.0), 0.2, 0.3) is None
    assert plan(BIG, box, (9.0, 5.0), (5.9, 5.0), 0.2, 0.3) is not None  # just outside
    assert plan(BIG, box, (5.65, 5.0), (9.0, 5.0), 0.2, 0.3) is None  # the start, too
    two = box + [((-5.0, -5.0), (0.5, 0.5), 0.0)]  # a second box, listed after it
    assert plan(BIG, two, (9.0, 5.0), (5.65, 5.0), 0.2, 0.3) is None


def test_a_start_or_goal_off_the_floor_is_refused_and_one_touching_its_edge_is_not():
    floor, r = (0.0, 0.0, 10.0, 10.0), 0.3
    assert plan(floor, [], (0.1, 5.0), (5.0, 5.0), 0.2, r) is None  # the start's disc
    assert plan(floor, [], (5.0, 5.0), (9.9, 5.0), 0.05, r) is None  # the goal's
    res = plan(floor, [], (5.0, 5.0), (10.0 - r, 5.0), 0.05, r)  # the disc touches the wall
    assert res.length == pytest.approx(10.0 - r - 5.0 - 0.05, abs=1e-12)


def _scene(bounds, boxes, goal, goal_radius):
    from types import SimpleNamespace

    return SimpleNamespace(bounds=bounds, goal=np.asarray(goal, float), goal_radius=goal_radius,
                           boxes=[SimpleNamespace(center=np.asarray(c, float),
                                                  half=np.asarray(h, float), yaw=y)
                                  for c, h, y in boxes])


def test_distance_field_is_the_planners_length_and_reads_its_grid_bilinearly():
    from qoselm_mj.world.planner import DistanceField

    bounds = (-5.0, -3.0, 5.0, 4.0)  # the grid's origin is not (0, 0)
    boxes = [((0.0, 0.0), (1.0, 0.5), 0.3), ((2.5, 2.0), (0.4, 0.4), 0.0)]
    goal, g_r, r, step = (3.5, -1.5), 0.4, 0.25, 0.5
    field = DistanceField(_scene(bounds, boxes, goal, g_r), radius=r, resolution=step)
    assert field.exact([goal])[0] == 0.0  # inside the goal disc
    assert field.exact([(3.5, 1.0)])[0] == pytest.approx(2.5 - g_r, abs=1e-12)  # in sight
    for p in [(-3.0, 1.0), (0.0, 2.0), (-2.0, -2.5), (4.5, 3.5)]:
        assert field.exact([p])[0] == pytest.approx(plan(bounds, boxes, p, goal, g_r, r).length,
                                                    rel=1e-9)
    rng = np.random.default_rng(8)
    pts = np.concatenate([rng.uniform([-4.7, -2.7], [4.7, 3.7], (40, 2)),
                          [(0.0, -2.7), (-3.0, -2.6), (4.7, 0.2)]])  # next to the floor's edge
    for x, y in pts:
        fx, fy = (x - bounds[0]) / step, (y - bounds[1]) / step
        j, i = int(fx), int(fy)
        cx, cy = bounds[0] + step * np.array([j, j + 1]), bounds[1] + step * np.array([i, i + 1])
        v = field.exact([(cx[0], cy[0]), (cx[1], cy[0]), (cx[0], cy[1]), (cx[1], cy[1])])
        tx, ty = fx - j, fy - i
        want = ((1 - ty) * ((1 - tx) * v[0] + tx * v[1]) + ty * ((1 - tx) * v[2] + tx * v[3])
                if np.isfinite(v).all() else field.exact([(x, y)])[0])
        assert field(x, y) == pytest.approx(want, rel=1e-12, abs=1e-12), (x, y)


def test_many_boxes_give_a_free_path_of_its_stated_length():
    # 20 boxes: 640 polygon vertices, more than one block of the visibility graph's rows
    rng = np.random.default_rng(9)
    boxes = [((x + rng.uniform(-0.3, 0.3), y + rng.uniform(-0.3, 0.3)), (0.4, 0.3), 0.0)
             for x in (3.0, 7.0, 11.0, 15.0, 19.0) for y in (3.0, 7.0, 11.0, 15.0)]
    r = 0.3
    res = plan((0.0, 0.0, 22.0, 18.0), boxes, (1.0, 1.0), (21.0, 17.0), 0.3, r)
    seg = np.diff(res.waypoints, axis=0)
    assert res.length == pytest.approx(np.hypot(*seg.T).sum(), rel=1e-9)
    assert res.length < np.hypot(20.0, 16.0) * 1.1  # a few bends, no long detour
    pts = res.waypoints[:-1, None] + np.linspace(0, 1, 200)[None, :, None] * seg[:, None]
    pts = pts.reshape(-1, 2)
    for c, h, _ in boxes:
        out = np.maximum(np.abs(pts - c) - h, 0.0)
        assert np.hypot(*out.T).min() >= r - 1e-6  # the disc never enters a box


def test_a_finer_arc_step_gives_a_path_closer_to_the_exact_one():
    # The grown square's corners are circumscribed polygons of their arcs: finer steps
    # give a shorter path, never shorter than the exact rounded-corner one.
    t, arc = _tangent_and_arc((-3, 0), (-1, 1), 0.5, math.pi / 2)
    exact = 2 * (t + arc) + 2.0
    coarse = plan(BIG, [((0, 0), (1, 1), 0.0)], (-3, 0), (3, 0), 1e-9, 0.5).length
    fine = plan(BIG, [((0, 0), (1, 1), 0.0)], (-3, 0), (3, 0), 1e-9, 0.5, arc_step=0.02).length
    assert exact - 1e-9 <= fine < coarse
    assert fine - exact < 0.2 * (coarse - exact)


def test_a_gap_exactly_as_wide_as_the_disc_is_passable():
    # The box spans the floor from y = 0.4 to its top edge: the only way past is the
    # 0.4 m gap below it, exactly the disc's width.  The grown box's bottom vertices lie
    # on the line y = r the disc's centre may touch (touching is allowed), so the path
    # runs along it; 1 micrometre narrower and there is no path.
    bounds, r = (0.0, 0.0, 4.0, 2.0), 0.2
    res = plan(bounds, [((2.0, 1.2), (0.3, 0.8), 0.0)], (0.5, 1.0), (3.5, 1.0), 0.1, r)
    assert res is not None
    assert res.waypoints[:, 1].min() == pytest.approx(r, abs=1e-9)
    assert plan(bounds, [((2.0, 1.2 - 1e-6), (0.3, 0.8), 0.0)], (0.5, 1.0), (3.5, 1.0),
                0.1, r) is None


def test_tangent_pairs_are_the_pairs_leaving_both_ends_outside_their_polygons():
    # _TangentTest's contract, written out: a pair (i < j) passes iff at each end on a
    # polygon, cross(d, prev - a) and cross(d, next - a) have one sign or one is zero
    # (d = b - a; at b the same with -d); a source passes at its end in every direction.
    from qoselm_mj.world.geometry import inflated_box_polygon
    from qoselm_mj.world.planner import _TangentTest

    rng = np.random.default_rng(11)
    polys = [inflated_box_polygon(rng.uniform(-3, 3, 2), rng.uniform(0.2, 0.8, 2),
                                  rng.uniform(-np.pi, np.pi), 0.25) for _ in range(3)]
    sources = rng.uniform(-4, 4, (3, 2))
    nodes = np.concatenate([sources] + polys)
    prev = np.concatenate([sources] + [np.roll(p, 1, axis=0) for p in polys])
    nxt = np.concatenate([sources] + [np.roll(p, -1, axis=0) for p in polys])
    on_polygon = np.arange(len(nodes)) >= len(sources)

    def cross(d, u):
        return d[..., 0] * u[..., 1] - d[..., 1] * u[..., 0]

    i, j = np.triu_indices(len(nodes), 1)
    d = nodes[j] - nodes[i]
    at_i = cross(d, prev[i] - nodes[i]) * cross(d, nxt[i] - nodes[i])
    at_j = cross(-d, prev[j] - nodes[j]) * cross(-d, nxt[j] - nodes[j])
    want = ((at_i >= 0) | ~on_polygon[i]) & ((at_j >= 0) | ~on_polygon[j])
    scale = np.einsum("ij,ij->i", d, d) * 0.25 ** 2
    assert np.all((np.abs(at_i) > 1e-9 * scale) | (at_i == 0))  # no near-tie to round
    test = _TangentTest(nodes, prev, nxt, on_polygon)
    for blocks in ([(0, len(nodes))], [(0, 5), (5, 40), (40, len(nodes))]):
        got = np.concatenate([np.stack(test.pairs(a, b), axis=1) for a, b in blocks])
        assert {tuple(p) for p in got} == set(zip(i[want], j[want]))
    assert 0 < want.sum() < len(want) // 2  # the test prunes, and keeps the sides


def test_the_visibility_graph_is_every_free_tangent_segment_among_free_vertices():
    # _VisibilityGraph's contract written out on a scene with overlapping boxes and one
    # against the floor's edge: the nodes are the sources and the grown boxes' vertices
    # that lie on the floor (within the disc's radius of its edge) and outside every other
    # grown box; the edges are the node pairs that are tangent at both ends (each vertex
    # judged with its neighbours on its own polygon) and free, weighted by their length;
    # the sink edges run from every node that sees it to the nearest point of the goal disc.
    from scipy.sparse import triu

    from qoselm_mj.world.geometry import inflated_box_polygon, polygon_halfplanes
    from qoselm_mj.world.planner import _segments_free, _VisibilityGraph

    bounds, r, goal, g_r = (0.0, 0.0, 6.0, 4.0), 0.2, np.array([5.5, 3.4]), 0.3
    boxes = [((2.0, 2.0), (0.6, 0.3), 0.4), ((2.5, 2.3), (0.3, 0.7), -0.2),
             ((4.2, 0.25), (0.5, 0.3), 0.1), ((4.0, 3.0), (0.2, 0.2), 0.9)]
    polys = [inflated_box_polygon(c, h, y, r) for c, h, y in boxes]
    planes = [polygon_halfplanes(p) for p in polys]
    start = np.array([[0.5, 0.5]])
    g = _VisibilityGraph(bounds, polys, goal, g_r, r, start)

    verts, prev, nxt = [], [], []
    for k, p in enumerate(polys):
        for m, v in enumerate(p):
            on_floor = (bounds[0] + r <= v[0] <= bounds[2] - r) and \
                (bounds[1] + r <= v[1] <= bounds[3] - r)
            inside = any(np.all(nrm @ v - off < -1e-9) for q, (nrm, off) in enumerate(planes)
                         if q != k)
            if on_floor and not inside:
                verts.append(v)
                prev.append(p[m - 1])
                nxt.append(p[(m + 1) % len(p)])
    verts = np.array(verts)
    assert 0 < len(verts) < sum(map(len, polys))  # some vertices are dropped, some kept
    np.testing.assert_array_equal(g.nodes, np.concatenate([start, verts]))

    def cross(d, u):
        return d[..., 0] * u[..., 1] - d[..., 1] * u[..., 0]

    nodes, n = g.nodes, len(g.nodes)
    i, j = np.triu_indices(n, 1)
    d = nodes[j] - nodes[i]
    prev, nxt = np.concatenate([start, prev]), np.concatenate([start, nxt])
    ok_i = (cross(d, prev[i] - nodes[i]) * cross(d, nxt[i] - nodes[i]) >= 0) | (i == 0)
    ok_j = cross(-d, prev[j] - nodes[j]) * cross(-d, nxt[j] - nodes[j]) >= 0
    aabbs = np.array([[*p.min(0), *p.max(0)] for p in polys])
    keep = ok_i & ok_j
    keep[keep] = _segments_free(nodes[i[keep]], nodes[j[keep]], planes, aabbs)
    want = {(a, b): np.hypot(*(nodes[b] - nodes[a])) for a, b in zip(i[keep], j[keep])}
    far = np.hypot(*(nodes - goal).T)
    entry = goal + (nodes - goal) * (g_r / far)[:, None]
    sees = _segments_free(nodes, entry, planes, aabbs)
    want.update({(a, n): far[a] - g_r for a in np.flatnonzero(sees)})
    got = triu(g.graph).tocoo()
    assert dict(zip(zip(got.row, got.col), got.data)) == pytest.approx(want, rel=1e-12)
    assert (far[sees] - g_r).min() < 1.0  # a sink edge shorter than a metre among them


def test_plan_at_its_boundaries_returns_the_start_and_the_radius_it_planned_for():
    floor, r = (0.0, 0.0, 10.0, 10.0), 0.3
    on_edge = plan(floor, [], (5.0, 5.0), (5.0, 5.5), 0.5, r)  # the start on the disc's edge
    assert on_edge.length == 0.0 and on_edge.radius == r
    np.testing.assert_array_equal(on_edge.waypoints, [[5.0, 5.0]])
    touching = plan(floor, [((5.0, 5.0), (0.5, 0.5), 0.0)], (r, 5.0), (9.0, 5.0), 0.2, r)
    assert touching is not None and touching.radius == r  # the start's disc touches the wall


def test_shortest_path_and_the_distance_field_use_the_arc_step_they_are_given():
    from qoselm_mj.world.planner import DistanceField

    bounds, boxes, goal, g_r, r = (-5.0, -3.0, 5.0, 4.0), [((0.0, 0.0), (1.0, 0.5), 0.3)], \
        (3.5, 0.5), 0.3, 0.25
    scene = _scene(bounds, boxes, goal, g_r)
    scene.start, scene.plan_radius = np.array([-3.5, 0.2, 0.0]), r
    for step in (0.05, 0.7):
        want = plan(bounds, boxes, (-3.5, 0.2), goal, g_r, r, arc_step=step).length
        assert shortest_path(scene, arc_step=step).length == want
        field = DistanceField(scene, radius=r, arc_step=step)
        assert field.exact([(-3.5, 0.2)])[0] == pytest.approx(want, rel=1e-12)
    assert plan(bounds, boxes, (-3.5, 0.2), goal, g_r, r, arc_step=0.05).length < want


def test_disc_entries_are_the_nearest_points_of_the_disc():
    from qoselm_mj.world.planner import _disc_entries

    goal, g_r = np.array([1.0, 2.0]), 0.3
    pts = np.array([[1.1, 2.1], [1.0, 2.3], [1.5, 2.0], [1.0, 6.0]])  # in, on, 0.5 m, 4 m
    entry, dist = _disc_entries(pts, goal, g_r)
    np.testing.assert_allclose(entry, [[1.1, 2.1], [1.0, 2.3], [1.3, 2.0], [1.0, 2.3]],
                               atol=1e-15)
    np.testing.assert_allclose(dist, [0.0, 0.0, 0.2, 3.7], atol=1e-15)


def test_the_distance_field_is_infinite_where_the_disc_cannot_be_or_the_goal_not_reached():
    from qoselm_mj.world.geometry import inflated_box_polygon
    from qoselm_mj.world.planner import DistanceField

    bounds, r = (0.0, 0.0, 10.0, 10.0), 0.3
    boxes = [((5.0, 5.0), (1.0, 1.0), 0.2)]
    field = DistanceField(_scene(bounds, boxes, (8.0, 8.0), 0.2), radius=r, resolution=0.5)
    d = field.exact([(5.0, 3.9), (0.1, 5.0), (r, 5.0), (2.0, 2.0)])  # in the grown box, ...
    assert np.isinf(d[:2]).all() and np.isfinite(d[2:]).all()  # ... off the floor, touching
    assert field(10.0, 10.0) == np.inf and field(0.0, 5.0) == np.inf  # reads on the edge
    poly = inflated_box_polygon(*boxes[0], r)
    assert all(np.isclose(poly, v).all(axis=1).any() for v in field.verts)  # only its vertices
    ring = [((8.0, 6.5), (1.6, 0.1), 0), ((8.0, 9.5), (1.6, 0.1), 0), ((6.5, 8.0), (0.1, 1.6), 0),
            ((9.5, 8.0), (0.1, 1.6), 0)]
    walled = DistanceField(_scene(bounds, ring, (8.0, 8.0), 0.2), radius=r)
    assert walled.exact([(2.0, 2.0)])[0] == np.inf  # the goal is enclosed


def test_a_read_next_to_a_blocked_row_of_the_grid_is_still_bilinear():
    from qoselm_mj.world.planner import DistanceField

    bounds, step = (0.0, 0.0, 6.0, 6.0), 0.5
    field = DistanceField(_scene(bounds, [((3.0, 4.0), (1.0, 0.4), 0.0)], (1.0, 1.0), 0.2),
                          radius=0.2, resolution=step)
    for y in np.arange(0.25, 6.0, step):  # fill the whole grid
        for x in np.arange(0.25, 6.0, step):
            field(x, y)
    g = field.grid
    i, j = next((i, j) for i in range(g.shape[0] - 2) for j in range(g.shape[1] - 1)
                if np.isfinite(g[i:i + 2, j:j + 2]).all() and np.isinf(g[i + 2, j:j + 2]).any())
    x, y = (j + 0.3) * step, (i + 0.6) * step
    v = g[i:i + 2, j:j + 2]
    want = 0.4 * (0.7 * v[0, 0] + 0.3 * v[0, 1]) + 0.6 * (0.7 * v[1, 0] + 0.3 * v[1, 1])
    assert field(x, y) == pytest.approx(want, rel=1e-12)
    assert field.exact([(x, y)])[0] != pytest.approx(want, rel=1e-6)  # not the exact value


def test_planning_past_sides_parallel_to_its_segments_warns_nothing():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a 0/0 of the clipping would be a RuntimeWarning
        res = plan((0.0, 0.0, 4.0, 2.0), [((2.0, 1.2), (0.3, 0.8), 0.0)], (0.5, 1.0),
                   (3.5, 1.0), 0.1, 0.2)
    assert res is not None


def test_the_continued_field_is_finite_and_continuous_where_the_model_cannot_hold_the_robot():
    """The goal reward's geodesic distance (DistanceField.continued): inside a grown box or
    within the robot's radius of the floor edge the field is inf; two such reads in a row
    made the reward's progress inf - inf = NaN (it poisoned hand-arena runs).  continued
    reads |q - p| + d(p) there, p the nearest point the model holds."""
    from qoselm_mj.world.geometry import inflated_box_polygon
    from qoselm_mj.world.planner import DistanceField

    bounds, r = (0.0, 0.0, 10.0, 10.0), 0.3
    boxes = [((5.0, 5.0), (1.0, 1.0), 0.0)]
    field = DistanceField(_scene(bounds, boxes, (8.0, 8.0), 0.2), radius=r, resolution=0.5)
    left = 5.0 - 1.0 - r  # the grown box's left side at y = 5
    xs = left + np.array([-0.2, -0.1, -1e-3, 1e-3, 0.1, 0.2])
    plain = np.array([field(x, 5.0) for x in xs])
    cont = np.array([field.continued(x, 5.0) for x in xs])
    assert np.isfinite(plain[:3]).all() and np.isinf(plain[3:]).all()
    np.testing.assert_array_equal(cont[:3], plain[:3])  # unchanged where the field is finite
    edge = field.continued(left + 1e-9, 5.0)
    np.testing.assert_allclose(cont[3:], edge + xs[3:] - left, rtol=1e-6)  # |q - p| + d(p)
    assert abs(edge - field(left - 1e-9, 5.0)) < 0.05  # continuous within the grid's error
    # Off the floor's usable part: the nearest point the disc fits on, plus the distance to it.
    assert field(0.1, 5.0) == np.inf
    np.testing.assert_allclose(field.continued(0.1, 5.0), field(r, 5.0) + (r - 0.1), rtol=1e-9)
    # A corner of the circumscribed polygon: inside it, yet outside the true grown box.
    poly = inflated_box_polygon(*boxes[0], r)
    corner = poly[np.argmax(poly[:, 0] + poly[:, 1])] * 0.999 + np.array([5.0, 5.0]) * 0.001
    assert field(*corner) == np.inf and np.isfinite(field.continued(*corner))
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1.0, 11.0, (400, 2))
    assert np.isfinite([field.continued(*p) for p in pts]).all()


def test_a_geodesic_reward_is_finite_on_a_step_inside_a_grown_box():
    """The step that poisoned a hand-arena run (hand_long_wall, q-oselm-ensemble seed 100,
    geodesic reward, training episode 6, step 88): the robot had entered the long wall's
    grown box without touching it, then drove into it; before and after lay inside the grown
    box, the reward was inf - inf = NaN.  Its state, replayed: the reward is finite."""
    from qoselm_mj.world.task import load

    qpos = [5.091133306077564, 9.146907049014622, 0.03948889012680772, 0.8595651172230551,
            0.005757708177112112, 0.009774209136206411, -0.5109003062101503,
            203.60459997638745, 198.21563086777414]
    qvel = [0.14680784304014644, -0.2593723154257066, -5.094458771401356e-16,
            0.033802421168219215, 0.00013267253299401426, -1.489604729611401,
            11.249681599561482, 3.749921787233213]
    env = load("hand_long_wall", goal_reward="geodesic", time_limit=120.0)
    env.reset()
    ph, task = env.physics, env.task
    ph.data.qpos[:], ph.data.qvel[:] = qpos, qvel
    ph.forward()
    x, y, yaw = ph.robot_pose()
    task._state = task._measure(ph, x, y, yaw)  # the task's measure of where the robot is
    assert task._field(x, y) == np.inf  # inside the grown box: the planner's model says no
    from qoselm_mj.world.actions import ActionSet

    ts = env.step(ActionSet().command(0))
    assert np.isfinite(ts.reward)


def test_the_continued_field_leaves_a_box_at_the_floor_edge_on_its_free_side():
    """A grown box that reaches over the floor edge: projecting onto its nearest side and
    back onto the floor goes round in circles; the nearest held point is found directly
    (DistanceField._nearest_free), on the box's free side."""
    from qoselm_mj.world.planner import DistanceField

    f = DistanceField(_scene((0.0, 0.0, 10.0, 10.0), [((5.0, 0.35), (1.0, 0.3), 0.0)],
                             (5.0, 3.0), 0.2), radius=0.3, resolution=0.5)
    top = 0.35 + 0.3 + 0.3
    for y in (0.30, 0.32, 0.34, 0.36, 0.40):
        assert f(5.0, y) == np.inf
        np.testing.assert_allclose(f.continued(5.0, y), (top - y) + f(5.0, top + 1e-6),
                                   atol=1e-5)


def test_onto_floor_clamps_to_the_part_of_the_floor_the_disc_fits_on():
    from qoselm_mj.world.planner import DistanceField

    r = 0.3
    f = DistanceField(_scene((0.0, 1.0, 10.0, 8.0), [], (5.0, 4.0), 0.2), radius=r)
    cases = {(-1.0, 4.0): (r, 4.0), (11.0, 4.0): (10.0 - r, 4.0), (5.0, 0.0): (5.0, 1.0 + r),
             (5.0, 9.0): (5.0, 8.0 - r), (-1.0, 9.0): (r, 8.0 - r), (4.0, 5.0): (4.0, 5.0)}
    for q, want in cases.items():
        np.testing.assert_array_equal(f._onto_floor(np.array(q)), want)


def test_out_of_polygon_is_the_nearest_boundary_point_pushed_out():
    from qoselm_mj.world.geometry import box_corners, polygon_halfplanes
    from qoselm_mj.world.planner import _out_of_polygon

    yaw = 0.3
    poly = box_corners((2.0, 1.0), (1.0, 0.5), yaw)[0]  # counter-clockwise, rotated
    c, s = np.cos(yaw), np.sin(yaw)
    u, v = np.array([c, s]), np.array([-s, c])  # the box's axes
    centre = np.array([2.0, 1.0])
    nrm, off = polygon_halfplanes(poly)
    for local, want_local in (((0.6, 0.1), (1.0, 0.1)), ((0.1, 0.3), (0.1, 0.5)),
                              ((-0.2, -0.35), (-0.2, -0.5)), ((-0.8, 0.05), (-1.0, 0.05))):
        p = centre + local[0] * u + local[1] * v
        want = centre + want_local[0] * u + want_local[1] * v
        out = _out_of_polygon(p, poly, push=1e-6)
        away = (want - p) / np.linalg.norm(want - p)
        np.testing.assert_allclose(out, want + 1e-6 * away, atol=1e-12)
        assert (nrm @ out - off > 0).any()  # outside one side at least: not inside
    edge = centre + 1.0 * u + 0.2 * v  # on a side: out along its outward normal
    np.testing.assert_allclose(_out_of_polygon(edge, poly, push=1e-3), edge + 1e-3 * u,
                               atol=1e-12)


def test_continued_falls_back_to_the_nearest_way_point_where_no_held_point_reaches():
    """A goal inside a closed ring of walls: the floor outside the ring reaches no goal,
    so a point in a grown box outside reads the last resort, straight to the way-point
    nearest in |q - v| + d(v) (the ring's inner vertices)."""
    from qoselm_mj.world.planner import DistanceField

    ring = [((7.5, 5.5), (2.1, 0.1), 0), ((7.5, 9.5), (2.1, 0.1), 0),
            ((5.5, 7.5), (0.1, 2.1), 0), ((9.5, 7.5), (0.1, 2.1), 0)]
    inner = [((7.0, 7.0), (0.3, 0.3), 0)]  # its grown corners: way-points inside the ring
    f = DistanceField(_scene((0.0, 0.0, 10.0, 10.0), ring + inner + [((2.0, 2.0), (0.5, 0.5), 0)],
                             (8.5, 8.5), 0.2), radius=0.3)
    q = (2.0, 2.6)  # in the free box's grown polygon, outside the ring
    assert f(*q) == np.inf and f(2.0, 3.5) == np.inf  # unreachable from there
    want = float(np.min(np.hypot(*(f.verts - np.array(q)).T) + f.d_verts))
    assert np.isfinite(want) and f.continued(*q) == want


def test_nearest_free_finds_the_nearest_held_point_among_overlapping_and_edge_boxes():
    """_nearest_free against brute force: for points inside the grown boxes (two that
    overlap, so the nearest held point may be a crossing of their sides, and one over the
    floor edge), the first candidate is held and no held point is nearer; the candidates
    come nearest first."""
    from qoselm_mj.world.planner import DistanceField

    r = 0.3
    boxes = [((5.0, 5.0), (1.0, 0.5), 0.0), ((5.8, 5.6), (0.5, 1.0), 0.4),
             ((2.0, 0.3), (0.8, 0.3), 0.0)]
    f = DistanceField(_scene((0.0, 0.0, 10.0, 10.0), boxes, (8.0, 8.0), 0.2), radius=r)
    rng = np.random.default_rng(5)
    qs = [(5.9, 5.4), (6.4, 4.9), (5.0, 5.55), (4.2, 4.7), (2.0, 0.45), (1.2, 0.2),
          (6.3, 5.2), (5.35, 5.75)]
    for q in map(np.array, qs):
        assert not f._holds(q)[0]
        cand = f._nearest_free(q)
        assert len(cand) and f._holds(cand).all()
        d = np.hypot(*(cand - q).T)
        assert (np.diff(d) >= 0).all()
        cloud = q + rng.uniform(-1.5, 1.5, (200_000, 2))  # about 7 mm apart
        held = cloud[f._holds(cloud)]
        brute = np.hypot(*(held - q).T).min()
        assert d[0] <= brute + 1e-12 and brute <= d[0] + 0.02
    # In the notch where the two grown boxes meet, the nearest held point is where their
    # sides cross: neither a projection onto one side nor a vertex is held there.
    notch = np.array([6.0, 4.6])
    cand = f._nearest_free(notch)
    sides = [np.min(np.abs(nrm @ cand[0] - off)) for nrm, off in f.halfplanes[:2]]
    assert max(sides) < 1e-9  # on a side of each


def test_nearest_free_against_brute_force_everywhere_the_model_cannot_hold_the_robot():
    """The same check at 40 random points the model cannot hold, all over the floor: in
    the grown boxes, in their overlaps and within the robot's radius of each of the four
    floor edges; and the continued field is finite there."""
    from qoselm_mj.world.planner import DistanceField

    r = 0.3
    boxes = [((5.0, 5.0), (1.0, 0.5), 0.0), ((5.8, 5.6), (0.5, 1.0), 0.4),
             ((2.0, 0.3), (0.8, 0.3), 0.0), ((9.7, 3.0), (0.3, 0.6), 0.2),
             ((3.0, 9.6), (0.6, 0.3), -0.3), ((0.4, 7.0), (0.3, 0.5), 0.0)]
    f = DistanceField(_scene((0.0, 0.0, 10.0, 10.0), boxes, (8.0, 8.0), 0.2), radius=r,
                      resolution=0.25)
    rng = np.random.default_rng(11)
    pts = rng.uniform(-0.2, 10.2, (20_000, 2))
    qs = pts[~f._holds(pts)][:40]
    assert len(qs) == 40 and (qs[:, 0] < r).any() and (qs[:, 0] > 10 - r).any() \
        and (qs[:, 1] < r).any() and (qs[:, 1] > 10 - r).any()  # near all four edges
    for q in qs:
        cand = f._nearest_free(q)
        assert len(cand) and f._holds(cand).all()
        d = np.hypot(*(cand - q).T)
        cloud = q + rng.uniform(-1.0, 1.0, (120_000, 2))
        held = cloud[f._holds(cloud)]
        brute = np.hypot(*(held - q).T).min()
        assert d[0] <= brute + 1e-12 and brute <= d[0] + 0.02
        assert np.isfinite(f.continued(*q))


def test_nearest_on_segments_is_the_foot_of_the_perpendicular_clamped_to_the_segment():
    from qoselm_mj.world.planner import _nearest_on_segments

    a = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, -1.0]])  # three segments a + t e, t in [0, 1]
    e = np.array([[2.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    cases = {(-1.0, 0.5): [(0.0, 0.0), (1.0, 1.0), (2.0, -1.0)],  # before every start
             (3.0, 4.0): [(2.0, 0.0), (1.0, 3.0), (3.0, 0.0)],  # beyond every end
             (1.5, -2.0): [(1.5, 0.0), (1.0, 1.0), (2.0, -1.0)],
             (3.0, -1.0): [(2.0, 0.0), (1.0, 1.0), (2.5, -0.5)]}  # within the third
    for q, want in cases.items():
        np.testing.assert_allclose(_nearest_on_segments(np.array(q), a, e), want, atol=1e-15)


def test_nearest_free_and_continued_do_not_depend_on_where_the_floor_is():
    """Translating the whole scene (floor, boxes, goal) translates the nearest held points
    and leaves the continued field's values: here so that the origin lies between the
    query points and their nearest held points (the crossing in the notch of two grown
    boxes among them)."""
    from qoselm_mj.world.planner import DistanceField

    r = 0.3
    boxes = [((5.0, 5.0), (1.0, 0.5), 0.0), ((5.8, 5.6), (0.5, 1.0), 0.4)]
    f = DistanceField(_scene((0.0, 0.0, 10.0, 10.0), boxes, (8.0, 8.0), 0.2), radius=r)
    notch = np.array([6.0, 4.6])
    t = -(notch + f._nearest_free(notch)[0]) / 2
    moved = DistanceField(_scene((t[0], t[1], 10.0 + t[0], 10.0 + t[1]),
                                 [(np.add(c, t), h, y) for c, h, y in boxes], (8.0, 8.0) + t,
                                 0.2), radius=r)
    for q in map(np.array, [notch, (5.9, 5.4), (6.4, 4.9), (5.0, 5.55), (4.2, 4.7),
                            (6.3, 5.2), (5.35, 5.75)]):
        np.testing.assert_allclose(moved._nearest_free(q + t)[0], f._nearest_free(q)[0] + t,
                                   atol=1e-9)
        assert moved.continued(*(q + t)) == pytest.approx(f.continued(*q), abs=1e-9)


def test_nearest_free_and_continued_warn_nothing_next_to_parallel_or_collinear_sides():
    """Sides nearer to q than its nearest held candidate are crossed with each other:
    parallel ones (a grown box's bottom and the floor's edge line) have no crossing, and
    collinear ones (the tops of two equal grown boxes under a third) none either; neither
    may warn (a 0/0 or x/0 of the crossing's parameters)."""
    import warnings

    from qoselm_mj.world.planner import DistanceField

    r = 0.3
    edge = DistanceField(_scene((0.0, 0.0, 10.0, 10.0), [((5.0, 0.35), (1.0, 0.3), 0.0)],
                                (5.0, 3.0), 0.2), radius=r, resolution=0.5)
    boxes = [((3.0, 5.0), (1.0, 1.0), 0.0), ((7.0, 5.0), (1.0, 1.0), 0.0),
             ((5.0, 6.3), (2.0, 1.0), 0.0)]  # the third covers the gap between the others' tops
    under = DistanceField(_scene((0.0, 0.0, 10.0, 10.0), boxes, (5.0, 9.0), 0.2), radius=r)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        near_edge = edge._nearest_free(np.array([5.0, 0.3]))[0]
        near_gap = under._nearest_free(np.array([5.0, 6.35]))[0]
        values = edge.continued(5.0, 0.3), under.continued(5.0, 6.35)
    np.testing.assert_allclose(near_edge, (5.0, 0.35 + 0.3 + r), atol=1e-12)  # the top side
    np.testing.assert_allclose(near_gap, (5.0, 6.3 + 1.0 + r), atol=1e-12)  # the third's top
    assert np.isfinite(values).all()


def test_a_floor_all_under_a_grown_box_holds_no_point_and_the_continued_field_is_inf():
    """The continued field is infinite only where no held point reaches the goal and there
    are no way-points: here none at all (the box covers the floor, its grown corners lie
    off it)."""
    from qoselm_mj.world.planner import DistanceField

    f = DistanceField(_scene((0.0, 0.0, 4.0, 3.0), [((2.0, 1.5), (2.5, 2.0), 0.0)], (3.0, 2.0),
                             0.2), radius=0.3)
    assert len(f.verts) == 0
    for q in [(1.0, 1.0), (0.1, 2.9), (-1.0, 5.0)]:
        assert f._nearest_free(np.array(q)).shape == (0, 2)
        assert f.continued(*q) == np.inf


def test_continued_projects_out_of_overlapping_grown_boxes_one_after_the_other():
    """continued's p (its docstring): q projected out of the grown box it is in, repeated
    while that lands in another one.  At the corner where the two walls of hand_pocket's
    pocket meet, out of the south wall's grown top into the west wall, then out of that:
    into the pocket at their crossing (6.4, 6.5), or out of the west wall's left side
    (6.0, 6.5); not simply q's nearest held point, which can lie on the other side of the
    wall and read a way 2 m longer.  (The scene is moved by s off the grid's lines, so
    that p and the point 1e-6 m beyond it read the same grid cell.)"""
    from qoselm_mj.world.planner import DistanceField

    s = np.array([0.033, 0.047])
    walls = [((7.0, 6.3) + s, (0.85, 0.05), 0.0), ((6.2, 7.0) + s, (0.05, 0.75), 0.0)]
    f = DistanceField(_scene((0.0, 0.0, 10.0, 10.0), walls, (7.0, 7.0) + s, 0.3), radius=0.15)
    for q, p in (((6.21, 6.40), (6.4, 6.5)), ((6.17, 6.45), (6.0, 6.5))):
        q, p = np.array(q) + s, np.array(p) + s
        assert f(*q) == np.inf
        want = np.hypot(*(p - q)) + f(*p)
        assert f.continued(*q) == pytest.approx(want, abs=1e-5)
    q = np.array([6.21, 6.40]) + s
    nearest = f._nearest_free(q)[0]  # (6.0, 6.4) + s: outside the pocket
    np.testing.assert_allclose(nearest, (6.0, 6.4) + s, atol=1e-9)
    assert np.hypot(*(nearest - q)) + f(*nearest) > f.continued(*q) + 2.0


def test_continued_off_the_floor_of_a_walled_arena_is_the_floor_projections_value():
    """Off the floor's usable part the continued field is the distance to it plus the
    field where it lands, as in a bare arena (test above), also where the arena's walls
    are boxes whose grown sides lie on that edge (every shipped arena): a point on a
    grown side is held (touching is allowed), not pushed further."""
    from qoselm_mj.world.planner import DistanceField

    sc = load_scenario("hand_pocket")
    f = DistanceField(sc)
    r = f.radius
    for q, p in (((0.05, 0.5), (r, 0.5)), ((3.0, -0.2), (3.0, r)), ((10.1, 9.0), (10.0 - r, 9.0))):
        assert f(*q) == np.inf and np.isfinite(f(*p))
        assert f.continued(*q) == pytest.approx(np.hypot(*np.subtract(p, q)) + f(*p), rel=1e-12)
