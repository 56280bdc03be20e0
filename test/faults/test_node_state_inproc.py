"""Node state across checkpoints and numerical faults, driven in-process (no spinning needed).

The policy and teacher nodes are built in the test process and fed messages by calling their
callbacks directly: a checkpoint must restore everything a resumed node needs (step counters,
SAC weights, optimisers, normalisers, RNG streams, log offsets); a NaN action or loss must stop
the node with exit code 3 and leave the last good checkpoint untouched.
"""

import hashlib

import numpy as np
import pytest
import torch

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('ued_ros_msgs.msg')
from rclpy.parameter import Parameter  # noqa: E402

from ued_ros.core import checkpoint as ckpt  # noqa: E402
from ued_ros.core.errors import CheckpointError  # noqa: E402

OBS_DIM = 11


def _policy(ctx, tmp_path, **extra):
    from ued_ros.ros.policy_node import PolicyNode

    params = {'env': 'Hopper-v5', 'eval_interval': 0, 'sac.learning_starts': 20,
              'sac.update_interval': 10, 'sac.updates_per_interval': 2, 'sac.batch_size': 8,
              'sac.buffer_size': 5000, 'sac.hidden_sizes': [16, 16],
              'checkpoint_path': str(tmp_path / 'policy.pt'), 'checkpoint_every': 10 ** 6,
              'log_dir': str(tmp_path / 'logs'), **extra}
    return PolicyNode(context=ctx, start_parameter_services=False,
                      parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


def _feed(node, seqs, rng, episode_every=15):
    """Call the state and episode callbacks like a simulator would."""
    for seq in seqs:
        start = seq == 0 or seq % episode_every == 0
        obs = rng.normal(size=OBS_DIM).astype(np.float32).tolist()
        node._on_state(msgs.StateBatch(
            seq=seq, num_envs=1, obs_dim=OBS_DIM, obs=obs, reward=[float(rng.normal())],
            terminated=[False], truncated=[start and seq > 0], fault=[False],
            episode_start=[start], final_obs=obs, level_id=[1], learn=[True]))
        if start and seq > 0:
            lv = msgs.Level(level_id=1, env_id='Hopper-v5', names=['gravity', 'gear_scale'],
                            values=[9.81, 1.0], learn=True, origin='dr')
            node._on_sim_episode(msgs.EpisodeResult(
                role='protagonist', slot=0, episode_index=seq // episode_every - 1,
                end_seq=seq, level=lv, episode_return=float(seq), length=episode_every))


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_policy_checkpoint_restores_everything_and_logs_continue(ctx, tmp_path):
    rng = np.random.default_rng(0)
    a = _policy(ctx, tmp_path)
    _feed(a, range(0, 61), rng)
    assert a.updates_run > 0
    a.save_checkpoint()
    at_ckpt = a.steps
    _feed(a, range(61, 91), rng)  # rows written after the checkpoint, then a SIGKILL
    rows_after = [r for r in (tmp_path / 'logs/episodes.csv').read_text().splitlines()[1:]
                  if int(r.split(',')[0]) > at_ckpt]
    assert rows_after
    a_state = ckpt.load(tmp_path / 'policy.pt')
    a.destroy_node()

    b = _policy(ctx, tmp_path, resume=True)
    assert (b.steps, b.updates_run) == (a_state['steps'], a_state['updates_run'])
    mine, saved = b.agent.state_dict(), a_state['agent']
    for net in ('actor', 'critic', 'critic_target'):
        for k, v in saved[net].items():
            assert torch.equal(mine[net][k], v), f'{net}.{k}'
    for opt in ('actor_opt', 'critic_opt', 'alpha_opt'):
        for pid, st in saved[opt]['state'].items():
            for k, v in st.items():
                assert torch.equal(torch.as_tensor(mine[opt]['state'][pid][k]),
                                   torch.as_tensor(v)), f'{opt}.{pid}.{k}'
    assert torch.equal(mine['log_alpha'], saved['log_alpha'])
    for norm in ('obs_norm', 'reward_norm'):
        for k in ('mean', 'var'):
            assert torch.equal(mine[norm]['rms'][k], saved[norm]['rms'][k])
    assert mine['rng']['act'] == saved['rng']['act']
    assert mine['rng']['sample'] == saved['rng']['sample']
    assert torch.equal(mine['rng']['update'], saved['rng']['update'])
    assert mine['schedule'] == saved['schedule'] and mine['counters'] == saved['counters']
    # The first row the resumed node writes cuts the log back to the checkpoint.
    _feed(b, range(0, 31), np.random.default_rng(1))
    steps = [int(r.split(',')[0]) for r in
             (tmp_path / 'logs/episodes.csv').read_text().splitlines()[1:]]
    assert steps == sorted(set(steps)) and steps[-1] > at_ckpt
    assert not set(rows_after) & set((tmp_path / 'logs/episodes.csv').read_text().splitlines())
    b.destroy_node()


@pytest.mark.parametrize('fault', ['action', 'loss'])
def test_nan_stops_with_exit_3_and_keeps_the_last_good_checkpoint(ctx, tmp_path, fault):
    rng = np.random.default_rng(0)
    node = _policy(ctx, tmp_path)
    _feed(node, range(0, 31), rng)
    node.save_checkpoint()
    good = _digest(tmp_path / 'policy.pt')
    if fault == 'action':
        # Both ways the node may act (plain, or with log pi for the soft TD scores).
        node.agent.act = lambda obs, **kw: np.full((1, 3), np.nan)
        node.agent.act_with_log_prob = lambda obs, **kw: (np.full((1, 3), np.nan),
                                                          np.zeros(1))
    else:
        with torch.no_grad():
            for p in node.agent.critic.parameters():
                p.fill_(float('nan'))
    _feed(node, range(31, 60), rng)
    assert node.done and node.exit_code == 3
    node.save_checkpoint()  # what close() or a later schedule would do
    node.close()
    assert _digest(tmp_path / 'policy.pt') == good
    state = ckpt.load(tmp_path / 'policy.pt')
    assert all(torch.isfinite(v).all() for v in state['agent']['critic'].values())
    node.destroy_node()


def test_non_finite_weights_are_never_saved(ctx, tmp_path):
    node = _policy(ctx, tmp_path)
    _feed(node, range(0, 21), np.random.default_rng(0))
    with torch.no_grad():
        next(node.agent.actor.parameters()).view(-1)[0] = float('inf')
    node.save_checkpoint()
    assert not (tmp_path / 'policy.pt').exists()
    node.destroy_node()


def _teacher(ctx, tmp_path, algo, **extra):
    from ued_ros.ros.teacher_node import TeacherNode

    params = {'algo': algo, 'env': 'Hopper-v5', 'checkpoint_path': str(tmp_path / 't.pt'),
              'log_dir': str(tmp_path / 'logs'), **extra}
    return TeacherNode(context=ctx, start_parameter_services=False,
                       parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


def test_teacher_resume_checks_the_algorithm_and_never_reuses_level_ids(ctx, tmp_path):
    t = _teacher(ctx, tmp_path, 'plr')
    # From episode 1: episode 0 waits for a policy's results link (test_teacher_start_graph).
    for i in range(1, 6):
        t._on_request(msgs.LevelAssignment(role='protagonist', slot=0, episode_index=i,
                                           instance=1))
    t.save_checkpoint()
    for i in range(6, 10):  # handed out after the checkpoint, then the teacher dies
        t._on_request(msgs.LevelAssignment(role='protagonist', slot=0, episode_index=i,
                                           instance=1))
    t.logs['levels'].close()
    t.destroy_node()
    with pytest.raises(CheckpointError, match="algo 'plr'"):
        _teacher(ctx, tmp_path, 'accel', resume=True)
    r = _teacher(ctx, tmp_path, 'plr', resume=True)
    assert r.teacher.new_level_id() == 10  # ids 1-9 were handed out
    r.destroy_node()


def test_checkpoint_replay_restores_the_replay_buffer(ctx, tmp_path):
    a = _policy(ctx, tmp_path, checkpoint_replay=True)
    _feed(a, range(0, 41), np.random.default_rng(0))
    a.save_checkpoint()
    size = len(a.agent.replay)
    a.destroy_node()
    b = _policy(ctx, tmp_path, resume=True, checkpoint_replay=True)
    assert len(b.agent.replay) == size > 0 and not b.refilling
    b.destroy_node()
    c = _policy(ctx, tmp_path / 'other', resume=True)  # no checkpoint there: a fresh start
    assert c.steps == 0 and c.resumed_from is None
    c.destroy_node()
