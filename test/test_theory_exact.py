"""The exact tiny-scene model of nbv_planner.theory against hand-computed values."""
import math

import numpy as np
import pytest

from nbv_planner.theory import RayModel, binary_entropy, random_model


def one_ray_model(priors, ray):
    # a single sensor with a single view of one ray
    return RayModel(np.array(priors), (((tuple(ray),),),))


def test_one_ray_of_two_fair_voxels():
    # outcomes: first voxel occupied (1/2), second occupied (1/4), ray passes (1/4)
    m = one_ray_model([0.5, 0.5], (0, 1))
    assert m.prior_entropy() == pytest.approx(2.0)
    assert m.information_gain([(0, 0)]) == pytest.approx(1.5, abs=1e-12)
    # the far voxel stays unknown only when the near one is occupied
    assert m.expected_posterior_entropy([(0, 0)]) == pytest.approx(0.5, abs=1e-12)
    np.testing.assert_allclose(m.reveal_probability([(0, 0)]), [1.0, 0.5], atol=1e-12)


def test_one_ray_gain_is_the_occlusion_aware_sum():
    # noise-free first-hit rays: E[gain] = sum_v prod_{u before v} (1 - p_u) H(p_v), the OA sum
    p = [0.2, 0.7, 0.4]
    m = one_ray_model(p, (2, 0, 1))
    h = binary_entropy(np.array(p))
    expected = h[2] + (1 - p[2]) * h[0] + (1 - p[2]) * (1 - p[0]) * h[1]
    assert m.information_gain([(0, 0)]) == pytest.approx(expected, abs=1e-12)
    assert m.occlusion_aware_score([(0, 0)], joint=True) == pytest.approx(expected, abs=1e-12)


def test_two_opposite_sensors_reveal_everything():
    # sensor 0 looks along (0, 1), sensor 1 along (1, 0): together both voxels are always seen
    m = RayModel(np.array([0.5, 0.5]), ((((0, 1),),), (((1, 0),),)))
    assert m.information_gain([(0, 0)]) == pytest.approx(1.5)
    assert m.information_gain([(1, 0)]) == pytest.approx(1.5)
    assert m.information_gain([(0, 0), (1, 0)]) == pytest.approx(2.0)
    assert m.expected_posterior_entropy([(0, 0), (1, 0)]) == pytest.approx(0.0, abs=1e-12)
    # greedy over the one joint action (0, 0) gets it all in one step; a second adds nothing
    assert m.greedy_closed_loop_gain(1) == pytest.approx(2.0)
    assert m.greedy_closed_loop_gain(2) == pytest.approx(2.0)


def greedy_trap():
    """Greedy takes A (4 bits) first and then gets 1 more; B then C gets 3 + 3.

    Length-one rays on fair voxels: a view's gain is its voxel count. Sensor 1 has one view of
    a voxel already known (prior 0), so a joint action is sensor 0's choice.
    """
    priors = np.array([0.5] * 6 + [0.0])
    a = tuple((v,) for v in (1, 2, 4, 5))
    b = tuple((v,) for v in (0, 1, 2))
    c = tuple((v,) for v in (3, 4, 5))
    return RayModel(priors, ((a, b, c), (((6,),),)))


def test_greedy_trap_values():
    m = greedy_trap()
    assert m.information_gain([(0, 0)]) == pytest.approx(4.0)
    assert m.greedy_closed_loop_gain(2) == pytest.approx(5.0)
    best, seq = m.best_open_loop(2)
    assert best == pytest.approx(6.0)
    assert sorted(seq) == [(1, 0), (2, 0)]
    assert m.optimal_closed_loop_gain(2) == pytest.approx(6.0)
    assert m.greedy_closed_loop_gain(2) >= 0.5 * best


def test_closed_loop_greedy_adapts_to_what_it_saw():
    # view A looks along (0, 1), B sees voxel 1 from the other side, C sees voxel 2 (a lower
    # entropy h2). After A, B is worth 1 bit only when voxel 0 was occupied (voxel 1 hidden),
    # else C is the better second view; an open-loop plan has to commit before seeing.
    p2 = 0.11
    h2 = float(binary_entropy(p2))
    priors = np.array([0.5, 0.5, p2, 0.0])
    sensor0 = (((0, 1),), ((1,),), ((2,),))
    m = RayModel(priors, (sensor0, (((3,),),)))
    closed = 1.5 + 0.5 * 1.0 + 0.5 * h2
    assert m.greedy_closed_loop_gain(2) == pytest.approx(closed, abs=1e-12)
    assert m.optimal_closed_loop_gain(2) == pytest.approx(closed, abs=1e-12)
    assert m.best_open_loop(2)[0] == pytest.approx(max(2.0, 1.5 + h2), abs=1e-12)
    assert m.greedy_closed_loop_gain(2) > m.best_open_loop(2)[0] + 0.1


def test_information_gain_matches_expected_entropy_reduction_on_random_models():
    rng = np.random.default_rng(3)
    for _ in range(20):
        m = random_model(rng, num_voxels=int(rng.integers(3, 8)))
        views = m.all_views()
        for size in (1, 2, 3):
            pick = [views[i] for i in rng.choice(len(views), size, replace=False)]
            gain = m.information_gain(pick)
            assert gain == pytest.approx(
                m.prior_entropy() - m.expected_posterior_entropy(pick), abs=1e-10)
            # posterior of an unrevealed voxel is its prior: gain = sum_v P(revealed) H(X_v)
            assert gain == pytest.approx(
                float(m.reveal_probability(pick) @ binary_entropy(m.priors)), abs=1e-10)


def test_configurations_and_probabilities():
    m = one_ray_model([0.25, 0.5, 1.0], (0,))
    assert m.configurations.shape == (8, 3)
    assert len({tuple(r) for r in m.configurations}) == 8
    assert m.probabilities.sum() == pytest.approx(1.0)
    # X_2 = 1 surely: every configuration with bit 2 clear has probability 0
    assert np.all(m.probabilities[m.configurations[:, 2] == 0] == 0.0)
    assert m.probabilities[0b111] == pytest.approx(0.25 * 0.5)


@pytest.mark.parametrize('bad', [
    dict(priors=[0.5, 1.5], views=((((0,),),),)),
    dict(priors=[0.5], views=((((1,),),),)),
    dict(priors=[0.5, 0.5], views=((((0, 0),),),)),
    dict(priors=[0.5], views=()),
    dict(priors=[0.5] * 17, views=((((0,),),),)),
])
def test_bad_models_are_refused(bad):
    with pytest.raises(ValueError):
        RayModel(np.array(bad['priors']), bad['views'])


def test_bad_horizon_and_view_are_refused():
    m = one_ray_model([0.5], (0,))
    with pytest.raises(ValueError):
        m.greedy_closed_loop_gain(0)
    with pytest.raises(ValueError):
        m.information_gain([(1, 0)])
    assert math.isclose(m.greedy_closed_loop_gain(1), 1.0)
