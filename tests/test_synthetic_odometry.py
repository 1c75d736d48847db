"""Synthetic odometry: reference increments plus seeded noise, said so, reproducible."""

import numpy as np
import pytest

from sensors.errors import ConfigError
from sensors.geometry import between, compose
from sensors.logs.synthetic import parse_sigmas, synthetic_odometry
from sensors.types import Observation


def _log(n=50, seed=0):
    rng = np.random.default_rng(seed)
    pose = np.array([2.0, -1.0, 0.3])
    out = []
    for i in range(n):
        out.append(Observation(i, 0.2 * i, pose, None, None, pose))  # odometry = the answer
        pose = compose(pose, [rng.uniform(0.1, 0.3), 0.0, rng.normal(0, 0.2)])
    return out


def test_noise_free_sigmas_give_the_reference_increments():
    obs = _log()
    synth = synthetic_odometry(obs, (0, 0, 0, 0), seed=1)
    for a, b, sa, sb in zip(
        obs[:-1], obs[1:], synth.observations[:-1], synth.observations[1:], strict=True
    ):
        np.testing.assert_allclose(
            between(sa.odom_pose, sb.odom_pose), between(a.true_pose, b.true_pose), atol=1e-12
        )


def test_noise_is_seeded_grows_with_motion_and_keeps_the_reference():
    obs = _log()
    a = synthetic_odometry(obs, parse_sigmas("0.05,0.01,0.01,0.05"), seed=3)
    b = synthetic_odometry(obs, parse_sigmas("0.05,0.01,0.01,0.05"), seed=3)
    c = synthetic_odometry(obs, parse_sigmas("0.05,0.01,0.01,0.05"), seed=4)
    pa = np.array([o.odom_pose for o in a.observations])
    assert np.array_equal(pa, np.array([o.odom_pose for o in b.observations]))
    assert not np.array_equal(pa, np.array([o.odom_pose for o in c.observations]))
    truth = np.array([o.true_pose for o in obs])
    drift = np.hypot(*(pa[-1, :2] - truth[-1, :2]))
    assert 0.01 < drift < 5.0  # the noise is there, and of the size asked for
    assert all(np.array_equal(o.true_pose, t) for o, t in zip(a.observations, truth, strict=True))
    np.testing.assert_array_equal(pa[0], truth[0])


def test_turning_on_the_spot_with_a_backward_jitter_gets_small_noise():
    """A 30° turn with 1 cm of backward jitter: the rot1-trans-rot2 model would read ~180°."""
    obs = [Observation(0, 0.0, np.zeros(3), None, None, np.zeros(3))]
    obs.append(Observation(1, 0.2, np.zeros(3), None, None, np.array([-0.01, 0.0, 0.5236])))
    errors = []
    for seed in range(200):
        synth = synthetic_odometry(obs, (0.05, 0.01, 0.01, 0.05), seed)
        errors.append(synth.observations[1].odom_pose[2] - 0.5236)
    assert np.std(errors) == pytest.approx(0.05 * 0.5236 + 0.01 * 0.01, rel=0.15)


def test_every_output_can_say_so():
    synth = synthetic_odometry(_log(5), (0.05, 0.01, 0.01, 0.05), seed=7)
    assert "synthetic odometry" in synth.note and "seed 7" in synth.note
    assert synth.provenance["synthetic_odometry"] is True
    assert synth.provenance["sigmas"] == [0.05, 0.01, 0.01, 0.05]


@pytest.mark.parametrize("text", ["0.1,0.1", "a,b,c,d", "0.1,0.1,-1,0", "nan,0,0,0"])
def test_bad_sigmas_are_refused(text):
    with pytest.raises(ConfigError, match="--synthetic-odometry"):
        parse_sigmas(text)


def test_an_observation_without_reference_is_refused():
    obs = _log(3)
    obs[1] = Observation(1, 0.2, np.zeros(3))
    with pytest.raises(ConfigError, match="observation 1 has none"):
        synthetic_odometry(obs, (0, 0, 0, 0), seed=0)


@pytest.mark.realdata
def test_a_corrected_log_gets_odometry_that_is_not_its_answer(shared_data):
    from sensors.logs import read_carmen

    log = read_carmen(shared_data / "seattle-corrected.log.gz")
    synth = synthetic_odometry(log.observations, parse_sigmas("0.05,0.01,0.01,0.05"), seed=0)
    odom = np.array([o.odom_pose for o in synth.observations])
    truth = np.array([o.true_pose for o in log.observations])
    assert len(odom) == 241
    assert np.max(np.hypot(*(odom[:, :2] - truth[:, :2]).T)) > 0.1
