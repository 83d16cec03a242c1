"""The k-d tree inside Attention RRT* (``rrt_kernel``) against a numpy brute force.

RRT* asks the tree two questions: the node nearest to a sample among the nodes the sample
dominates (``kd_nearest_below``: a monotone tree only grows forwards), and every node within
a radius of a new node (``kd_within``). Both are answered under the kernel's metric: the
weighted L-infinity time max_i |b_i - a_i| / v_i (``TIME``) or the Euclidean length. Here
every answer is compared with a scan over all nodes: random point sets in 2 to 6 dimensions,
integer grids where ties and duplicates are the rule (all arithmetic exact: integer
coordinates, speeds powers of two), and degenerate sets (one point repeated, points on a
line, points inserted in sorted order, which makes the tree a chain).
"""

from __future__ import annotations

import numpy as np
import pytest

from attnplan.scheduling.rrt_kernel import EUCLIDEAN, TIME, kd_insert, kd_nearest_below, kd_within

METRICS = {"time": TIME, "euclidean": EUCLIDEAN}


class KdTree:
    """The kernel's flat arrays for ``points``, inserted in order (node 0 is the root)."""

    def __init__(self, points: np.ndarray, speeds: np.ndarray, metric: str):
        n, m = points.shape
        # Room for more nodes than there are, as in rrt.py (capacity > size).
        self.nodes = np.zeros((n + 3, m))
        self.nodes[:n] = points
        self.left = np.full(n + 3, -1, np.int64)
        self.right = np.full(n + 3, -1, np.int64)
        self.dim = np.zeros(n + 3, np.int64)
        self.stack = np.empty(n + 3, np.int64)
        self.out = np.empty(n + 3, np.int64)
        self.inverse_speeds = 1.0 / speeds
        self.metric = METRICS[metric]
        self.size = n
        for k in range(n):
            kd_insert(self.nodes, self.left, self.right, self.dim, k)

    def nearest_below(self, target: np.ndarray) -> tuple[int, float]:
        node, d = kd_nearest_below(self.nodes, self.left, self.right, self.dim, target, self.inverse_speeds, self.metric, self.stack)
        return int(node), float(d)

    def within(self, centre: np.ndarray, radius: float) -> set[int]:
        count = kd_within(self.nodes, self.left, self.right, self.dim, centre, radius, self.inverse_speeds, self.metric, self.stack, self.out)
        found = self.out[:count].tolist()
        assert len(found) == len(set(found)), "a node reported twice"
        return set(found)


def brute_distances(points: np.ndarray, query: np.ndarray, speeds: np.ndarray, metric: str) -> np.ndarray:
    """Distance from every point to ``query``: the same formula per point, no pruning."""
    delta = np.abs(query[None, :] - points)
    if metric == "time":
        return (delta * (1.0 / speeds)[None, :]).max(axis=1)
    return np.sqrt((delta * delta).sum(axis=1))


def check_structure(tree: KdTree, points: np.ndarray) -> None:
    """Every node hangs in the tree once, left below its parent's split, right at or above it."""

    def subtree(k: int) -> list[int]:
        members = []
        todo = [k]
        while todo:
            j = todo.pop()
            members.append(j)
            todo += [c for c in (tree.left[j], tree.right[j]) if c >= 0]
        return members

    assert sorted(subtree(0)) == list(range(len(points)))
    m = points.shape[1]
    for k in range(len(points)):
        d, split = tree.dim[k], points[k, tree.dim[k]]
        for child in (tree.left[k], tree.right[k]):
            if child >= 0:
                assert tree.dim[child] == (d + 1) % m
        if tree.left[k] >= 0:
            assert (points[subtree(tree.left[k]), d] < split).all()
        if tree.right[k] >= 0:
            assert (points[subtree(tree.right[k]), d] >= split).all()


def check_queries(points, speeds, metric, targets, radii, *, exact: bool) -> tuple[int, int]:
    """Compare every nearest-below and within-radius answer with the brute force.

    ``exact``: the data are small integers and powers of two, so distances are exact and a
    node at exactly the radius must be found. Otherwise a node within 1e-9 of the radius may
    go either way (the tree compares the radius per coordinate, the scan the whole distance).
    Returns how many nearest queries had ties and how many radius queries found nodes, for
    the callers to check that the cases they set up really occurred.
    """
    tree = KdTree(points, speeds, metric)
    check_structure(tree, points)
    ties, nonempty = 0, 0
    for target in targets:
        d = brute_distances(points, target, speeds, metric)
        below = (points <= target[None, :]).all(axis=1)
        node, distance = tree.nearest_below(target)
        if not below.any():
            assert distance == np.inf
        else:
            best = d[below].min()
            assert below[node], f"node {node} is not dominated by {target}"
            assert distance == pytest.approx(best, rel=1e-12, abs=0 if exact else 1e-12)
            assert d[node] == pytest.approx(best, rel=1e-12, abs=0 if exact else 1e-12)
            ties += int((d[below] == best).sum() > 1)
        for radius in radii:
            found = tree.within(target, radius)
            if exact:
                expected = set(np.flatnonzero(d <= radius).tolist())
                assert found == expected, (target, radius)
            else:
                sure = set(np.flatnonzero(d <= radius - 1e-9).tolist())
                maybe = set(np.flatnonzero(d <= radius + 1e-9).tolist())
                assert sure <= found <= maybe, (target, radius)
            nonempty += bool(found)
    return ties, nonempty


@pytest.mark.parametrize("metric", ["time", "euclidean"])
@pytest.mark.parametrize("m", [2, 3, 4, 5, 6])
def test_random_points_agree_with_brute_force(m, metric):
    rng = np.random.default_rng([m, len(metric)])
    speeds = rng.uniform(0.3, 3.0, m)
    for n in (1, 2, 7, 300):
        points = rng.uniform(0.0, 10.0, (n, m))
        points[0] = 0.0  # RRT*'s root: the start, dominated by every sample
        targets = np.concatenate([rng.uniform(0.0, 10.0, (60, m)), points[rng.integers(0, n, 10)], rng.uniform(-10.0, 0.0, (3, m))])
        scale = 10.0 / speeds.min() if metric == "time" else 10.0 * np.sqrt(m)
        radii = [0.0, 0.05 * scale, 0.2 * scale, 2 * scale]
        _, nonempty = check_queries(points, speeds, metric, targets, radii, exact=False)
        assert nonempty >= len(targets)  # every target in the box is within 2 * scale of node 0


@pytest.mark.parametrize("metric", ["time", "euclidean"])
@pytest.mark.parametrize("m", [2, 3, 4, 5, 6])
def test_ties_and_duplicates_on_an_integer_grid(m, metric):
    """Coordinates 0..3 in 2-6 dimensions: many nodes share coordinates, many are equal, and
    many are at exactly the radius (kept: the kernel's test is <=)."""
    rng = np.random.default_rng([m, 7, len(metric)])
    speeds = rng.choice([0.5, 1.0, 2.0, 4.0], m)
    points = rng.integers(0, 4, (200, m)).astype(float)
    points[0] = 0.0
    points[1:40] = points[rng.integers(0, 200, 39)]  # duplicates
    targets = np.concatenate([rng.integers(0, 4, (40, m)).astype(float), points[rng.integers(0, 200, 20)]])
    radii = [0.0, 0.5, 1.0, 2.0, 4.0] if metric == "time" else [0.0, 1.0, np.sqrt(2.0), 2.0, 3.0]
    ties, nonempty = check_queries(points, speeds, metric, targets, radii, exact=True)
    assert ties >= 20 and nonempty >= 100, (ties, nonempty)  # the ties this test is about happened


@pytest.mark.parametrize("metric", ["time", "euclidean"])
@pytest.mark.parametrize("case", ["one point", "all equal", "on a line", "sorted", "reverse sorted", "one coordinate"])
def test_degenerate_point_sets(case, metric):
    rng = np.random.default_rng(len(case))
    m, n = 4, 120
    speeds = np.array([1.0, 0.5, 2.0, 1.0])
    if case == "one point":
        points = np.zeros((1, m))
    elif case == "all equal":
        points = np.full((n, m), 2.0)
        points[0] = 0.0
    elif case == "on a line":  # x = t * (1, 2, 0, 3): every node dominates the one before
        points = np.outer(rng.integers(0, 20, n).astype(float), [1.0, 2.0, 0.0, 3.0])
        points[0] = 0.0
    elif case in ("sorted", "reverse sorted"):  # a chain: each node one level deeper
        line = np.sort(rng.integers(0, 30, n).astype(float))
        points = np.outer(line if case == "sorted" else line[::-1], np.ones(m))
    else:  # all but one coordinate zero
        points = np.zeros((n, m))
        points[:, 2] = rng.integers(0, 10, n)
    targets = np.concatenate([points, rng.integers(0, 30, (20, m)).astype(float), -np.ones((1, m))])
    radii = [0.0, 1.0, 4.0, 100.0]
    check_queries(points, speeds, metric, targets, radii, exact=True)


def test_nearest_below_never_answers_with_a_node_ahead_of_the_target():
    """The nearest node overall may be ahead of the target in one coordinate; RRT* must get
    the nearest dominated one (else the tree would step backwards)."""
    points = np.array([[0.0, 0.0], [4.0, 4.0], [5.25, 4.25], [1.0, 1.0]])
    tree = KdTree(points, np.ones(2), "time")
    assert tree.nearest_below(np.array([5.0, 4.5])) == (1, 1.0)  # (5.25, 4.25) is 0.25 away, but ahead in x
    assert tree.nearest_below(np.array([5.0, 3.5])) == (3, 4.0)  # (4, 4) is ahead in y
    assert tree.nearest_below(np.array([0.5, 9.0])) == (0, 9.0)
    assert tree.nearest_below(np.array([-1.0, 9.0]))[1] == np.inf
