"""Running statistics and the observation / reward normalisers."""

import io

import numpy as np
import torch

from ued_ros.core.sac import ObsNormalizer, RewardNormalizer, RunningMeanStd


def test_running_mean_std_matches_numpy_over_uneven_batches():
    rng = np.random.default_rng(0)
    rms = RunningMeanStd((3,))
    assert np.all(rms.mean == 0) and np.all(rms.var == 1) and rms.count == 0
    batches = [rng.normal(loc=[1.0, -2.0, 5.0], scale=[0.5, 3.0, 10.0], size=(n, 3))
               for n in (1, 7, 100, 2, 513)]
    for b in batches:
        rms.update(b)
    data = np.concatenate(batches)
    np.testing.assert_allclose(rms.mean, data.mean(0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(rms.var, data.var(0), rtol=1e-10)
    assert rms.count == len(data) and rms.mean.dtype == np.float64
    rms.update(np.zeros((0, 3)))
    assert rms.count == len(data)


def test_running_mean_std_prior_count_weighs_mean_0_var_1_as_pseudo_samples():
    prior = 1e-4  # the PPO generator's reward statistics (SB3 / dcd)
    rms = RunningMeanStd((), prior_count=prior)
    x = np.random.default_rng(2).normal(3.0, 2.0, size=50)
    rms.update(x[:20])
    rms.update(x[20:])
    n = len(x)
    mean = x.sum() / (n + prior)  # the prior sample sits at 0 with variance 1
    var = (prior * 1.0 + ((x - mean) ** 2).sum() + prior * mean ** 2) / (n + prior)
    np.testing.assert_allclose([float(rms.mean), float(rms.var)], [mean, var], rtol=1e-12)
    np.testing.assert_allclose(rms.std(1e-8), np.sqrt(var + 1e-8), rtol=1e-12)
    state = rms.state_dict()
    assert isinstance(state['count'], float) and state['count'] == n + prior
    clone = RunningMeanStd(())
    clone.load_state_dict(state)
    assert clone.count == n + prior and float(clone.var) == float(rms.var)


def test_obs_normalizer_normalises_clips_and_round_trips():
    rng = np.random.default_rng(1)
    norm = ObsNormalizer(4, clip=3.0)
    x = rng.normal(10.0, 2.0, size=(1000, 4))
    norm.update(x)
    z = norm.normalize(x)
    assert z.dtype == np.float32
    np.testing.assert_allclose(z.mean(0), 0.0, atol=0.02)
    assert np.abs(z).max() <= 3.0
    np.testing.assert_allclose(norm.normalize_torch(torch.from_numpy(x.astype(np.float32))),
                               z, rtol=1e-5, atol=1e-5)
    buf = io.BytesIO()
    torch.save(norm.state_dict(), buf)
    buf.seek(0)
    other = ObsNormalizer(4)
    other.load_state_dict(torch.load(buf, weights_only=True))
    np.testing.assert_array_equal(other.normalize(x), z)
    off = ObsNormalizer(4, enabled=False)
    off.update(x)
    np.testing.assert_array_equal(off.normalize(x), x.astype(np.float32))


def test_reward_normalizer_tracks_discounted_return_per_slot():
    rng = np.random.default_rng(2)
    gamma, slots, steps = 0.9, 3, 200
    norm = RewardNormalizer(slots, gamma, clip=100.0)
    rewards = rng.normal(1.0, 1.0, size=(steps, slots))
    ends = rng.random((steps, slots)) < 0.05
    ret = np.zeros(slots)
    seen = []
    for t in range(steps):
        norm.update(np.arange(slots), rewards[t], ends[t])
        ret = ret * gamma + rewards[t]
        seen.append(ret.copy())
        ret[ends[t]] = 0.0
        np.testing.assert_allclose(norm.returns, ret)
    np.testing.assert_allclose(norm.rms.var, np.var(np.concatenate(seen)), rtol=1e-10)
    scale = np.sqrt(np.var(np.concatenate(seen)) + 1e-8)
    np.testing.assert_allclose(norm.scale(), scale)
    np.testing.assert_allclose(norm.normalize(np.array([2.0])), [2.0 / scale], rtol=1e-6)


def test_reward_normalizer_slots_are_independent_and_clip():
    norm = RewardNormalizer(2, gamma=0.5, clip=1.0)
    norm.update([1], [4.0], [False])
    assert norm.returns.tolist() == [0.0, 4.0]
    norm.update([0], [2.0], [True])
    assert norm.returns.tolist() == [0.0, 4.0]
    norm.update([1], [0.0], [False])
    assert norm.returns.tolist() == [0.0, 2.0]
    assert np.abs(norm.normalize(np.array([1e6, -1e6]))).max() == 1.0
    state = norm.state_dict()
    fresh = RewardNormalizer(2, gamma=0.5, clip=1.0)
    fresh.load_state_dict(state)
    assert fresh.returns.tolist() == [0.0, 2.0] and fresh.scale() == norm.scale()
