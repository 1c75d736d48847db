"""The offline refinement: keyframes registered again at the optimised estimate, re-solved."""

from __future__ import annotations

import numpy as np
import pytest

from diktiometric.evaluation.trajectory import trajectory_errors
from diktiometric.map.mapping import Mapper
from diktiometric.map.refine import RefineConfig, follow_keyframes, refine_mapped, within_gate
from diktiometric.runners.simulate import observations_of
from graph.network import PlaceNetwork
from sensors.geometry import between, compose
from sensors.world import resolve_world


@pytest.fixture(scope="module")
def office():
    # A scan a metre round the office block, its loop closed: about a hundred keyframes.
    obs = observations_of(resolve_world("office"), seed=0, step_m=1.0)
    m = Mapper()
    for o in obs:
        m.process(o)
    m.finish()
    return obs, m


@pytest.fixture(scope="module")
def refined(office):
    obs, m = office
    return refine_mapped(m, obs)


def _ate(m: Mapper, obs, poses) -> float:
    stamps = np.array(m.trajectory.stamps_s)
    truth = np.array([o.true_pose for o in obs])
    return trajectory_errors(stamps, poses, np.array([o.stamp_s for o in obs]), truth).ate_rmse_m


def test_the_refined_office_is_no_worse_than_the_network_and_within_two_centimetres(
    office, refined
):
    obs, m = office
    poses, result = refined
    before, after = _ate(m, obs, m.poses_world()), _ate(m, obs, poses)
    assert after <= before + 0.002 and after < 0.02
    s = result.summary()
    assert s["keyframes"] == sum(m.trajectory.keyframe)
    assert s["sequential"] >= 0.9 * (s["keyframes"] - 1)
    assert s["overlap"] > 0  # the closed loop's second pass registered on the first


def test_a_slip_left_in_the_estimate_is_pulled_back_by_the_scans(office):
    obs, m = office
    # The solve starts from an estimate bent after the 40th keyframe (0.25 m and 3° about it):
    # the scans and the network's arcs bring it back.
    key = np.flatnonzero(m.trajectory.keyframe)
    net_poses = m.poses_world()
    T_pivot = net_poses[key[40]]
    T_slip = np.array([0.25, -0.1, np.deg2rad(3.0)])
    bent = net_poses.copy()
    for n in range(key[40] + 1, len(bent)):
        bent[n] = compose(compose(T_pivot, T_slip), between(T_pivot, net_poses[n]))
    m_bent = _with_poses(m, bent)
    assert _ate(m, obs, bent) > 0.1
    poses, _ = refine_mapped(m_bent, obs)
    assert _ate(m, obs, poses) < 0.02


def test_an_observation_between_keyframes_moves_with_its_keyframe():
    old = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.5, 0.2, 0.1], [2.0, 0.0, 0.0]])
    new_keys = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, np.pi / 2], [2.0, 1.0, 0.0]])
    out = follow_keyframes(old, [True, True, False, True], new_keys)
    np.testing.assert_allclose(out[[0, 1, 3]], new_keys)
    np.testing.assert_allclose(between(out[1], out[2]), between(old[1], old[2]), atol=1e-12)


def _chain(n: int, closed: bool) -> tuple[PlaceNetwork, dict]:
    """Keyframes 1 m apart along a straight corridor (odometric σ 5 cm, 1° a step), the last
    joined to the first by a tight fit when ``closed``."""
    net, poses = PlaceNetwork(), {}
    odom_cov = np.diag([0.05**2, 0.05**2, np.deg2rad(1.0) ** 2])
    for k in range(n):
        poses[k] = np.array([float(k), 0.0, 0.0])
        net.add_place(k, poses[k])
        if k:
            net.add_arc(k - 1, k, between(poses[k - 1], poses[k]), odom_cov)
    if closed:
        tight = np.diag([0.01**2, 0.01**2, np.deg2rad(0.25) ** 2])
        net.add_arc(0, n - 1, between(poses[0], poses[n - 1]), tight, loop=True)
    return net, poses


def test_the_gate_widens_with_the_networks_uncertainty_between_the_two_keyframes():
    fit_cov = np.diag([0.01**2, 0.01**2, np.deg2rad(0.25) ** 2])
    c = RefineConfig()
    covs = {}
    for closed in (False, True):
        net, poses = _chain(20, closed)
        [(rel, cov)] = net.relative_batch([(0, 19)], poses)
        np.testing.assert_allclose(rel, [19.0, 0.0, 0.0], atol=1e-9)
        covs[closed] = cov
    # 19 odometric steps: metres of σ across the chain; a tight fit between its ends: ~1 cm.
    assert np.sqrt(covs[False][1, 1]) > 0.5 and np.sqrt(covs[True][1, 1]) < 0.015
    off = np.array([0.0, 0.4, np.deg2rad(2.0)])  # a fit 0.4 m / 2° off the estimate
    assert within_gate(off, fit_cov, covs[False], c)  # the open corridor may be that far off
    assert not within_gate(off, fit_cov, covs[True], c)  # tied ends cannot: an alias
    assert not within_gate(off, fit_cov, None, c)  # the fixed gate: 0.3 m whatever the network
    assert within_gate(off / 4, fit_cov, None, c)
    # Never beyond the cap, however uncertain.
    assert not within_gate(np.array([0.0, 1.2, 0.0]), fit_cov, covs[False], c)
    assert not within_gate(np.array([0.0, 0.0, np.deg2rad(12.0)]), fit_cov, 100 * covs[False], c)


class _Posed:
    """A mapper whose world poses are given (the rest read from the real one)."""

    def __init__(self, mapper: Mapper, poses: np.ndarray) -> None:
        self._m, self._poses = mapper, poses

    def __getattr__(self, name):
        return getattr(self._m, name)

    def poses_world(self) -> np.ndarray:
        return self._poses.copy()


def _with_poses(m: Mapper, poses: np.ndarray) -> _Posed:
    return _Posed(m, poses)
