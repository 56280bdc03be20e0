"""Episode bookkeeping of the policy node: recording, score/result pairing, restarts, scoring.

Expected scores are computed by hand from the rules: normalised rewards r / reward_scale, the
(soft) TD error delta_t = r_t [- alpha log pi_t] + gamma V(s_{t+1}) - V(s_t) with V(s_T) = 0
when terminated, GAE A_t = delta_t + gamma lam A_{t+1}, scores times reward_scale.
"""

import numpy as np
import pytest

from ued_ros.core.episodes import Episode, EpisodeBook, Paired, score_episode, td_errors


def V(obs):
    """V(s) = s[0]: a value function the expected numbers can be worked out from."""
    return np.asarray(obs, np.float64)[:, 0]


def episode(log_probs=(0.5, -1.0)):
    # s_0 = 0, s_1 = 1; raw rewards 2, 4 (normalised by reward_scale 2: 1, 2).
    return Episode(obs=[np.array([0.0]), np.array([1.0])], log_probs=list(log_probs),
                   rewards=[2.0, 4.0])


KW = dict(reward_scale=2.0, alpha=2.0, gamma=0.5, lam=0.5)


@pytest.mark.parametrize('td, terminated, expected', [
    # plain, terminated (V(s_2) = 0): delta_1 = 2 - 1 = 1; delta_0 = 1 + 0.5 * 1 - 0 = 1.5;
    # A = [1.5 + 0.25 * 1, 1] = [1.75, 1]; mean |A| = 1.375, times 2 = 2.75.
    ('plain', True, 2.75),
    # plain, truncated, V(s_2) = 4: delta_1 = 2 + 2 - 1 = 3; A = [1.5 + 0.75, 3] = [2.25, 3];
    # mean 2.625, times 2 = 5.25.
    ('plain', False, 5.25),
    # soft: rewards - alpha log pi = [1 - 1, 2 + 2] = [0, 4]; terminated: delta_1 = 4 - 1 = 3,
    # delta_0 = 0 + 0.5 - 0 = 0.5; A = [0.5 + 0.75, 3] = [1.25, 3]; mean 2.125, times 2 = 4.25.
    ('soft', True, 4.25),
    # soft, truncated: delta_1 = 4 + 2 - 1 = 5; A = [0.5 + 1.25, 5] = [1.75, 5]; 3.375 * 2.
    ('soft', False, 6.75),
])
def test_score_episode_hand_computed(td, terminated, expected):
    out = score_episode(episode(), np.array([4.0]), terminated, V, td=td, **KW)
    assert set(out) == {'l1_value_loss', 'positive_value_loss', 'mean_value'}
    assert out['l1_value_loss'] == pytest.approx(expected)
    assert out['positive_value_loss'] == pytest.approx(expected)  # every A_t > 0 here
    assert out['mean_value'] == pytest.approx(0.5 * 2.0)  # mean V(s_t) in raw units


def test_terminal_episode_never_evaluates_the_final_observation():
    seen = []

    def value(obs):
        seen.append(np.asarray(obs).copy())
        return V(obs)

    out = score_episode(episode(), np.array([np.nan]), True, value, td='soft', **KW)
    assert out['l1_value_loss'] == pytest.approx(4.25)
    assert len(seen) == 1 and seen[0].shape == (2, 1)
    out = score_episode(episode(), np.array([4.0]), False, value, td='soft', **KW)
    assert len(seen) == 3 and seen[2].tolist() == [[4.0]]


def test_td_errors_soft_and_plain_differ_by_the_entropy_bonus():
    # Normalised scale: soft [0.5, 3], plain [1.5, 1] (terminated, see above).
    soft = td_errors(episode(), None, True, V, reward_scale=2.0, alpha=2.0, gamma=0.5)
    plain = td_errors(episode(), None, True, V, reward_scale=2.0, alpha=2.0, gamma=0.5,
                      td='plain')
    np.testing.assert_allclose(soft, [0.5, 3.0])
    np.testing.assert_allclose(plain, [1.5, 1.0])


def test_normalised_rewards_are_clipped_as_the_critic_saw_them():
    # reward_clip 0.75: normalised [1, 2] -> [0.75, 0.75]. Plain, terminated:
    # delta_1 = 0.75 - 1 = -0.25; delta_0 = 0.75 + 0.5 - 0 = 1.25; A_0 = 1.25 - 0.0625.
    # l1 = (1.1875 + 0.25) / 2 * 2 = 1.4375; positive = 1.1875 / 2 * 2 = 1.1875.
    out = score_episode(episode(), None, True, V, td='plain', reward_clip=0.75, **KW)
    assert out['l1_value_loss'] == pytest.approx(1.4375)
    assert out['positive_value_loss'] == pytest.approx(1.1875)


@pytest.mark.parametrize('ep, td, match', [
    (Episode(partial=True, obs=[np.zeros(1)], rewards=[1.0]), 'plain', 'partial'),
    (Episode(obs=[np.zeros(1)], rewards=[]), 'plain', 'at least one step'),
    (episode(log_probs=[0.1]), 'soft', 'got 1 log_probs for 2 steps'),
    (episode(), 'entropy', "'entropy' is not allowed; allowed: one of soft, plain"),
])
def test_score_episode_rejects(ep, td, match):
    with pytest.raises(ValueError, match=match):
        score_episode(ep, np.zeros(1), True, V, td=td, **KW)


def test_plain_scores_need_no_log_probs():
    out = score_episode(episode(log_probs=()), None, True, V, td='plain', **KW)
    assert out['l1_value_loss'] == pytest.approx(2.75)


def test_recording_aligns_states_log_probs_and_rewards():
    book = EpisodeBook(2)
    book.begin(0, np.array([0.0]))
    book.begin(1, np.array([10.0]), partial=True)
    book.record_log_probs(0, [0.1, 0.2])  # actions for slots 0 and 1
    assert book.step(0, 1.0, np.array([1.0]), ended=False) is None
    assert book.step(1, 5.0, np.array([11.0]), ended=False) is None
    book.record_log_probs(1, [0.3])  # a batch of slot 1 only (its own stream)
    book.record_log_probs(0, [0.4])
    ep = book.step(0, 2.0, np.array([100.0]), ended=True)  # s_2 is the next episode's reset
    assert [o.tolist() for o in ep.obs] == [[0.0], [1.0]]
    assert ep.log_probs == [0.1, 0.4] and ep.rewards == [1.0, 2.0] and not ep.partial
    new = book.episodes[0]
    assert [o.tolist() for o in new.obs] == [[100.0]] and new.rewards == []
    assert not new.partial and new.log_probs == []
    assert book.episodes[1].partial and book.episodes[1].log_probs == [0.2, 0.3]


@pytest.mark.parametrize('scores_first', [True, False])
def test_scores_pair_with_the_result_whichever_arrives_first(scores_first):
    book = EpisodeBook(1)
    scores = {'l1_value_loss': 1.0, 'positive_value_loss': 0.5, 'mean_value': 2.0}
    if scores_first:
        assert book.add_scores((0, 7), scores, step=70) is None
        assert book.add_result((0, 8), 'other episode') is None  # a different key waits
        paired = book.add_result((0, 7), 'result 7')
    else:
        assert book.add_result((0, 7), 'result 7') is None
        assert book.add_scores((0, 8), None, step=80) is None
        paired = book.add_scores((0, 7), scores, step=70)
    assert paired == Paired('result 7', scores, 70)
    assert book.waiting == ((0, 1) if scores_first else (1, 0))


def test_unscored_episode_pairs_with_none():
    book = EpisodeBook(1)
    assert book.add_scores((0, 3), None, step=30) is None
    assert book.add_result((0, 3), 'raw') == Paired('raw', None, 30)
    assert book.waiting == (0, 0)


def test_waiting_halves_are_bounded_oldest_first():
    book = EpisodeBook(1, keep=2)
    for seq in (1, 2, 3):
        book.add_result((0, seq), f'r{seq}')
    assert book.waiting == (0, 2)
    assert book.add_scores((0, 1), None, 1) is None  # (0, 1) was dropped
    assert book.add_scores((0, 3), None, 3) == Paired('r3', None, 3)


def test_restart_discards_interrupted_episodes_and_unpaired_halves():
    book = EpisodeBook(2)
    book.begin(0, np.array([0.0]))
    book.record_log_probs(0, [0.1])
    book.step(0, 1.0, np.array([1.0]), ended=False)
    book.add_result((1, 5), 'dead simulator, episode ending at seq 5')
    book.add_scores((0, 9), {'l1_value_loss': 1.0}, step=9)
    book.restart()
    assert book.episodes == [None, None] and book.waiting == (0, 0)
    # The restarted simulator reuses (slot, end_seq) keys: nothing stale pairs with them.
    assert book.add_scores((1, 5), None, step=5) is None
    assert book.add_result((0, 9), 'new episode ending at seq 9') is None
    # The interrupted episode never finishes: a step without a new first state is partial.
    ep = book.step(0, 1.0, np.array([2.0]), ended=True)
    assert ep.partial and ep.rewards == [1.0]


def test_book_rejects_bad_sizes():
    with pytest.raises(ValueError, match='num_slots = 0'):
        EpisodeBook(0)
    with pytest.raises(ValueError, match='keep = 0'):
        EpisodeBook(1, keep=0)


def test_restart_of_one_simulator_keeps_the_other_simulators_slots():
    # Two simulator processes: slots 0-1 (simulator 0) and 2-3 (simulator 1); 1 restarts.
    book = EpisodeBook(4)
    for s in range(4):
        book.begin(s, np.array([float(s)]))
        book.step(s, 1.0, np.array([10.0 + s]), ended=False)
    book.add_result((0, 7), 'sim 0 result')
    book.add_scores((1, 8), None, step=8)
    book.add_result((2, 7), 'dead sim 1 result')
    book.add_scores((3, 8), {'l1_value_loss': 1.0}, step=8)
    assert book.restart(range(2, 4)) == 2
    assert book.episodes[2] is None and book.episodes[3] is None
    assert book.episodes[0].rewards == [1.0] and book.episodes[1].obs[-1].tolist() == [11.0]
    assert book.waiting == (1, 1)
    # Simulator 0's halves still pair; simulator 1's stale halves never do.
    assert book.add_scores((0, 7), None, step=7) == Paired('sim 0 result', None, 7)
    assert book.add_result((1, 8), 'sim 0 slot 1') == Paired('sim 0 slot 1', None, 8)
    assert book.add_scores((2, 7), None, step=7) is None
    assert book.add_result((3, 8), 'new sim 1 episode') is None
    # Simulator 0's episode in flight goes on and finishes whole (not partial).
    ep = book.step(0, 2.0, np.array([5.0]), ended=True)
    assert not ep.partial and ep.rewards == [1.0, 2.0]
    with pytest.raises(ValueError, match=r'restart slots \[4\]; allowed: 0 to 3'):
        book.restart([4])
