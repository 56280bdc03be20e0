"""Recorded Hopper-v5 episodes: the soft TD error has mean ~0, the plain one ~ -alpha E[H].

With V(s) = E_pi[min Q - alpha log pi] and a critic near its soft Bellman fixed point
Q(s, a) = r + gamma E[V(s')], the plain TD error r + gamma V(s') - V(s) has mean
-alpha H(pi(.|s)) under the policy; the soft one, r - alpha log pi(a|s) + gamma V(s') - V(s),
mean 0. The agent's policy is its random initialisation with the log-std head set to a chosen
entropy (low: H ~ -8.5, so the plain error is biased *up* as after entropy collapse; high:
H ~ +2, biased *down* as early in training) and frozen (actor learning rate 1e-12, fixed
alpha), so a short SAC run (1500 steps, gamma 0.8, tau 0.05) brings the critic close to that
policy's soft Bellman fixed point. Episodes are then recorded as the policy node records them
(:class:`EpisodeBook`, log pi when the action is sampled) and their TD errors taken with
:func:`td_errors` (the numbers :func:`score_episode` builds on). The entropy the plain mean is
compared with is estimated independently, from fresh action samples at the visited states.
"""

import numpy as np
import pytest
import torch

from ued_ros.core.episodes import EpisodeBook, td_errors
from ued_ros.core.sac import SACAgent, SACConfig

gym = pytest.importorskip('gymnasium')
pytest.importorskip('mujoco')


def run(raw_log_std: float, alpha: float, seed: int = 0, train_steps: int = 1500,
        record_steps: int = 1000) -> dict:
    """Train the critic of a frozen policy briefly, record episodes, return TD statistics."""
    env = gym.make('Hopper-v5')
    cfg = SACConfig(hidden_sizes=(32, 32), batch_size=64, buffer_size=20_000, gamma=0.8,
                    tau=0.05, learning_starts=128, update_interval=1, updates_per_interval=1,
                    actor_lr=1e-12, autotune_alpha=False, init_alpha=alpha, value_samples=8,
                    seed=seed)
    agent = SACAgent(env.observation_space.shape[0], env.action_space.low,
                     env.action_space.high, cfg)
    with torch.no_grad():
        agent.actor.log_std_head.bias.fill_(raw_log_std)
    agent.numpy_actor.sync(agent.actor)
    obs, _ = env.reset(seed=seed)
    for _ in range(train_steps):
        action = agent.act(obs, random=agent.in_warmup)
        nxt, reward, term, trunc, _ = env.step(action)
        due = agent.observe(obs[None], action[None], np.array([reward]), nxt[None],
                            np.array([term]), np.array([trunc]))
        agent.update(due)
        obs = env.reset()[0] if term or trunc else nxt

    book, finished, steps = EpisodeBook(1), [], 0
    obs, _ = env.reset(seed=seed + 1000)
    book.begin(0, obs)
    while True:
        action, log_prob = agent.act_with_log_prob(obs[None])
        book.record_log_probs(0, log_prob)
        obs, reward, term, trunc, _ = env.step(action[0])
        steps += 1
        if term or trunc:
            final = obs
            obs, _ = env.reset()
            finished.append((book.step(0, reward, obs, ended=True), final, term))
            if steps >= record_steps:
                break
        else:
            book.step(0, reward, obs, ended=False)
    kw = dict(reward_scale=agent.reward_scale(), alpha=agent.alpha, gamma=cfg.gamma,
              reward_clip=cfg.reward_clip)
    soft = np.concatenate([td_errors(ep, fin, term, agent.value, td='soft', **kw)
                           for ep, fin, term in finished])
    plain = np.concatenate([td_errors(ep, fin, term, agent.value, td='plain', **kw)
                            for ep, fin, term in finished])
    states = np.concatenate([np.stack(ep.obs) for ep, _, _ in finished])
    _, fresh = agent.act_with_log_prob(np.repeat(states, 16, axis=0))
    entropy = float(-fresh.mean())
    return {'soft': float(soft.mean()), 'plain': float(plain.mean()), 'entropy': entropy,
            'alpha': agent.alpha, 'steps': soft.size}


@pytest.mark.slow
@pytest.mark.parametrize('raw_log_std, alpha, sign', [
    (-1.0, 0.1, +1),   # log std ~ -4.2 per dim: H ~ -8.5, plain TD biased up by ~ +0.85
    (0.458, 0.5, -1),  # log std ~ 0: H ~ +2, plain TD biased down by ~ -1.0
])
def test_soft_td_error_has_mean_zero_and_plain_minus_alpha_entropy(raw_log_std, alpha, sign):
    out = run(raw_log_std, alpha)
    bias = -out['alpha'] * out['entropy']  # the stated bias of the plain TD error
    assert out['steps'] >= 1000
    assert np.sign(bias) == sign and abs(bias) > 0.5  # a large bias (normalised reward units)
    assert abs(out['plain'] - bias) < 0.2 * abs(bias), out
    assert abs(out['soft']) < 0.2 * abs(out['plain']), out
