"""Loop closure's statistics: the joint marginal of two place frames, and the cycle check of
two loops (diktiometric/map/loop_closure.py, graph/network.py)."""

from __future__ import annotations

import gtsam
import numpy as np

from diktiometric.map import se2
from diktiometric.map.loop_closure import Loop, cycle_d2
from diktiometric.map.network import DiktiometricMap
from graph.network import PlaceNetwork
from sensors.geometry import between, compose

COV = np.diag([0.02**2, 0.03**2, 0.01**2])
STEP = np.array([1.0, 0.1, 0.3])


def _chain(net: PlaceNetwork, n: int) -> list[np.ndarray]:
    """``n`` places joined by arcs of one step; the true frames."""
    true = [np.zeros(3)]
    net.add_place(0, true[0])
    for k in range(1, n):
        true.append(compose(true[-1], STEP))
        net.add_place(k, true[-1])
        net.add_arc(k - 1, k, STEP, COV)
    net.update()
    return true


def test_relative_pose_covariance_is_the_joint_marginal_not_the_independent_one():
    net = PlaceNetwork(loop_kernel="gauss")
    true = _chain(net, 12)
    net.add_arc(11, 2, between(true[11], true[2]), COV, loop=True)
    net.update()
    ((T, cov),) = net.relative(8, [5])
    np.testing.assert_allclose(T, between(true[8], true[5]), atol=1e-6)
    # Monte Carlo over the two frames' joint Gaussian (a batch solve's marginals).
    graph, _ = net._graph(robust_loops=False)
    values = gtsam.Values()
    for p, X in net.estimates().items():
        values.insert(gtsam.symbol("p", p), gtsam.Pose2(*X))
    keys = [gtsam.symbol("p", 8), gtsam.symbol("p", 5)]
    J = gtsam.Marginals(graph, values).jointMarginalCovariance(keys).fullMatrix()
    L = np.linalg.cholesky(J)
    rng = np.random.default_rng(0)
    P8, P5 = gtsam.Pose2(*net.estimate(8)), gtsam.Pose2(*net.estimate(5))
    rel = P8.between(P5)
    xs = []
    for _ in range(20000):
        e = L @ rng.standard_normal(6)
        a = P8.compose(gtsam.Pose2.Expmap(e[:3]))
        b = P5.compose(gtsam.Pose2.Expmap(e[3:]))
        xs.append(gtsam.Pose2.Logmap(rel.between(a.between(b))))
    mc = np.cov(np.array(xs).T)
    np.testing.assert_allclose(np.diag(cov), np.diag(mc), rtol=0.1)
    # Three arcs apart, far less uncertain than the two frames' marginals composed as if
    # independent (each carries the drift from the anchor).
    indep = net.marginal_cov(8)[:2, :2].trace() + net.marginal_cov(5)[:2, :2].trace()
    assert cov[:2, :2].trace() < 0.5 * indep


def _map_with_chain(n: int) -> tuple[DiktiometricMap, list[np.ndarray]]:
    dmap = DiktiometricMap(loop_kernel="gauss")
    return dmap, _chain(dmap.network, n)


def _loop(true, q: int, c: int, offset=np.zeros(3)) -> Loop:
    return Loop(q, c, between(true[c], true[q]) + offset, se2.symmetrise(COV), "corners")


def test_two_loops_that_agree_close_a_consistent_cycle_and_a_shifted_one_does_not():
    dmap, true = _map_with_chain(20)
    one, two = _loop(true, 18, 3), _loop(true, 17, 4)
    assert cycle_d2(dmap, one, two) < 1.0
    assert cycle_d2(dmap, one, one) < 1e-9  # the same loop, zero-length chains
    # A loop off by 0.5 m along a corridor (an aliased match) breaks the cycle, however the
    # long chain between 3 and 18 has drifted: only the short chains enter.
    shifted = _loop(true, 17, 4, np.array([0.5, 0.0, 0.0]))
    assert cycle_d2(dmap, one, shifted) > 11.34


class _Frames:
    """Place frames and marginals, as much of a DiktiometricMap as the gate reads."""

    def __init__(self, rng: np.random.Generator, n: int) -> None:
        self.places = {k: None for k in range(n)}
        self._T = {k: rng.normal(0, [5, 5, 2]) for k in range(n)}
        self._cov = {}
        for k in range(n):
            A = rng.normal(0, 0.1, (3, 3))
            self._cov[k] = A @ A.T + 1e-4 * np.eye(3)

    def T_world_place(self, k: int) -> np.ndarray:
        return self._T[k]

    def cov_world_place(self, k: int) -> np.ndarray:
        return self._cov[k]

    def T_world_places(self, ids: list[int]) -> np.ndarray:
        return np.array([self._T[k] for k in ids])

    def cov_world_places(self, ids: list[int]) -> np.ndarray:
        return np.array([self._cov[k] for k in ids])


def test_the_gates_prefilter_keeps_exactly_what_the_per_place_gate_keeps():
    from diktiometric.map.loop_closure import LoopConfig, _gate_d2, _gate_d2_many, _independent

    rng = np.random.default_rng(7)
    frames = _Frames(rng, 400)
    config = LoopConfig(overlap_m=3.0, gate_chi2=9.0, skip_recent=3)
    kept = {c.place_id: c.d2 for c in _independent(frames, 399, config)}
    T_wQ, cov_wQ = frames.T_world_place(399), frames.cov_world_place(399)
    exact = {}
    for cid in range(396):
        T_Cw, cov_Cw = se2.inverse_cov(frames.T_world_place(cid), frames.cov_world_place(cid))
        T_CQ, cov = se2.compose_cov(T_Cw, cov_Cw, T_wQ, cov_wQ)
        d2 = _gate_d2(T_CQ, config.chain_cov_scale * cov, config.overlap_m)
        if d2 <= config.gate_chi2:
            exact[cid] = d2
    assert 0 < len(exact) < 396  # some places in, some out
    assert kept.keys() == exact.keys()
    for cid, d2 in kept.items():
        assert np.isclose(d2, exact[cid], rtol=1e-12)
    T = rng.normal(0, 5, (50, 3))
    covs = np.array([A @ A.T for A in rng.normal(0, 0.3, (50, 3, 3))])
    one_by_one = [_gate_d2(t, c, 3.0) for t, c in zip(T, covs, strict=True)]
    np.testing.assert_allclose(_gate_d2_many(T, covs, 3.0), one_by_one, rtol=1e-12)


def test_the_batched_independent_gate_is_se2s_compose_of_the_inverse():
    from diktiometric.map.loop_closure import LoopConfig, _gate_d2, _independent

    rng = np.random.default_rng(4)
    frames = _Frames(rng, 40)
    config = LoopConfig(overlap_m=3.0, gate_chi2=1e9, skip_recent=3)
    got = {c.place_id: c for c in _independent(frames, 39, config)}
    assert sorted(got) == list(range(36))
    for cid, cand in got.items():
        T_Cw, cov_Cw = se2.inverse_cov(frames.T_world_place(cid), frames.cov_world_place(cid))
        T_CQ, cov = se2.compose_cov(
            T_Cw, cov_Cw, frames.T_world_place(39), frames.cov_world_place(39)
        )
        cov = config.chain_cov_scale * cov
        np.testing.assert_allclose(cand.T_C_Q, T_CQ, atol=1e-12)
        np.testing.assert_allclose(cand.cov, se2.symmetrise(cov), rtol=1e-12, atol=1e-15)
        assert np.isclose(cand.d2, _gate_d2(T_CQ, cov, 3.0), rtol=1e-12)
