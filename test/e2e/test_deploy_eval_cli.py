"""``ued-ros deploy-eval`` as a user runs it: robot, deploy and recorder processes, the table
beside the lockstep evaluation, the bag, and its bad-input errors."""

import json
import subprocess

import numpy as np
import pytest

from ued_test_helpers import BIN, write_policy_checkpoint

from ued_ros.core.levels import level_space

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def _deploy_eval(ros_env, *args, timeout=240):
    return subprocess.run([str(BIN / 'ued-ros'), 'deploy-eval', *map(str, args)], env=ros_env,
                          capture_output=True, text=True, timeout=timeout)


def test_deploy_eval_table_bag_and_lockstep_ratio(ros_env, tmp_path):
    from ued_ros.bag import read_bag

    ckpt = write_policy_checkpoint(tmp_path / 'policy_protagonist.pt')
    out = tmp_path / 'de.json'
    res = _deploy_eval(ros_env, ckpt, '--level', 'default', '--level', '3',
                       '--latency-ms', '0,16', '--episodes', 2, '--max-episode-steps', 60,
                       '--out', out)
    assert res.returncode == 0, res.stdout + res.stderr
    result = json.loads(out.read_text())
    cells = {(c['level'], c['latency_ms']): c for c in result['cells']}
    assert set(cells) == {('default', 0.0), ('default', 16.0), ('level3', 0.0),
                          ('level3', 16.0)}
    for c in cells.values():
        assert len(c['returns']) == 2 and all(np.isfinite(c['returns']))
        assert c['episode_index'] == [0, 1]  # numbered from the reset, seeds 10000, 10001
        assert c['params'] == pytest.approx(level_space('Hopper-v5').make(
            {'gravity': 9.81 * (1.33 if c['level'] == 'level3' else 1.0),
             'gear_scale': 0.55 if c['level'] == 'level3' else 1.0}).as_dict())
        assert 4.0 < c['period_p50_ms'] < 12.0  # 125 Hz control: 8 ms
    for level in ('default', 'level3'):
        # Same checkpoint, level and seeds, no latency: real time reproduces lockstep closely
        # (short episodes of an untrained policy; exact unless a state came late).
        assert cells[(level, 0.0)]['ratio'] == pytest.approx(1.0, abs=0.25), res.stdout
    assert (tmp_path / 'de.md').read_text().count('| default |') == 2
    counts = {}
    for m in read_bag(result['bag']):
        counts[m.topic] = counts.get(m.topic, 0) + 1
        if m.topic.endswith('effort_controller/commands'):
            assert len(m.msg.data) == 3 and np.all(np.isfinite(m.msg.data))
    topics = {t.rsplit('/', 1)[-1] if 'effort' not in t else 'commands': n
              for t, n in counts.items()}
    assert topics.get('joint_states', 0) > 100 and topics.get('commands', 0) > 100
    assert topics.get('robot_episode', 0) >= 8


@pytest.mark.parametrize('args,named', [
    (['--latency-ms', '0,-5'], '-5'),
    (['--level', 'gravity=100'], '100'),
    (['--level', 'level7'], 'level7'),
    (['--episodes', '0'], '--episodes 0'),
    # The same level twice (here spelled two ways) would overwrite the first one's cells.
    (['--level', 'friction_scale=0.7', '--level', 'friction_scale=0.70'],
     "'friction_scale=0.7' again"),
])
def test_deploy_eval_bad_input_is_one_clear_error(ros_env, tmp_path, args, named):
    ckpt = write_policy_checkpoint(tmp_path / 'policy_protagonist.pt')
    res = _deploy_eval(ros_env, ckpt, '--out', tmp_path / 'x.json', *args, timeout=60)
    assert res.returncode == 2
    errors = [line for line in res.stderr.splitlines() if line.startswith('error:')]
    assert len(errors) == 1 and named in errors[0], res.stderr
    assert not (tmp_path / 'x.json').exists()


def test_deploy_eval_refuses_a_non_proprioceptive_checkpoint(ros_env, tmp_path):
    ckpt = write_policy_checkpoint(tmp_path / 'policy_protagonist.pt', 'Ant-v5', obs_dim=105,
                                   act_low=-np.ones(8), act_high=np.ones(8))
    res = _deploy_eval(ros_env, ckpt, '--out', tmp_path / 'x.json', timeout=60)
    assert res.returncode == 2 and 'cfrc_ext' in res.stderr and 'proprioceptive' in res.stderr
