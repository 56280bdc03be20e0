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


@pytest.fixture
def dm_cheetah():
    """dm_control's suite/cheetah.xml (a model shipped by another package; never imported)."""
    import importlib.util
    import pathlib

    spec = importlib.util.find_spec('dm_control')
    if spec is None:
        pytest.skip("could not import 'dm_control' (requirements-models.txt; scripts/setup.sh "
                    'installs it with --no-deps)')
    return pathlib.Path(spec.origin).parent / 'suite' / 'cheetah.xml'


def test_own_model_train_evaluate_deploy_eval_and_refusal_by_name(ros_env, tmp_path,
                                                                   dm_cheetah):
    """HalfCheetah-v5 on dm_control's cheetah (gear 90 on fthigh, not 120; other joint
    ranges): a short run, ``evaluate`` and ``deploy-eval`` on exactly that model, and another
    model refused by name and hash."""
    import hashlib
    import shutil
    import sys

    from ued_ros.core import checkpoint

    # A relative xml_file resolves against the current directory of ued-ros train.
    shutil.copytree(dm_cheetah.parent, tmp_path / 'robots')
    run = tmp_path / 'run'
    res = subprocess.run(
        [sys.executable, '-m', 'ued_ros.cli.main', 'train', '--env', 'HalfCheetah-v5',
         '--env-option', 'xml_file=robots/cheetah.xml', '--env-option', 'ctrl_cost_weight=0.05',
         '--steps', '1200', '--scale', 'smoke', '--no-record', '--run-dir', str(run)],
        env=ros_env, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    sha = hashlib.sha256(dm_cheetah.read_bytes()).hexdigest()
    info = json.loads((run / 'run.json').read_text())
    copy = run / 'model' / 'cheetah.xml'
    assert info['env_options'] == ['ctrl_cost_weight=0.05', f'xml_file={copy}']
    assert info['model']['sha256'] == sha and info['model']['name'] == 'cheetah.xml'
    assert info['model']['source'] == str((tmp_path / 'robots' / 'cheetah.xml').resolve())
    assert (run / 'model' / 'common' / 'materials.xml').is_file()
    state = checkpoint.load(run / 'checkpoints' / 'policy_protagonist.pt')
    assert state['model']['tree_sha256'] == info['model']['tree_sha256']
    assert state['env_options'] == info['env_options']
    print('train', info['model']['tree_sha256'][:12], res.stdout[-600:])

    ev = subprocess.run([str(BIN / 'ued-ros'), 'evaluate', str(run), '--episodes', '2',
                         '--json'], env=ros_env, capture_output=True, text=True, timeout=240)
    assert ev.returncode == 0, ev.stdout + ev.stderr
    result = json.loads(ev.stdout)
    assert result['model']['sha256'] == sha and result['env_options'] == info['env_options']
    assert set(result['levels']) == {'default', 'level1', 'level2', 'level3'}
    assert result['levels']['default']['lengths'] == [200, 200]  # the run's time limit
    print('evaluate', {k: round(v['mean'], 1) for k, v in result['levels'].items()})

    out = tmp_path / 'de.json'
    de = _deploy_eval(ros_env, run, '--level', 'default', '--episodes', 2,
                      '--max-episode-steps', 40, '--out', out, timeout=300)
    assert de.returncode == 0, de.stdout + de.stderr
    deployed = json.loads(out.read_text())
    assert deployed['model']['tree_sha256'] == info['model']['tree_sha256']
    cell = deployed['cells'][0]
    assert cell['lengths'] == [40, 40] and all(np.isfinite(cell['returns']))
    assert 30.0 < cell['period_p50_ms'] < 70.0  # 20 Hz control: frame_skip 5 x 0.01 s
    # Same model, checkpoint, level and seeds at 20 Hz (a 50 ms period leaves every state time
    # to arrive): real time reproduces lockstep (a ratio is unstable near a return of 0).
    assert abs(cell['mean'] - cell['lockstep_mean']) <= \
        0.1 * abs(cell['lockstep_mean']) + 0.5, de.stdout
    print('deploy-eval', {k: cell[k] for k in ('mean', 'lockstep_mean', 'ratio')})

    # The robot stand-in started from the checkpoint with Gymnasium's own cheetah: refused,
    # naming both models.
    gym_xml = 'xml_file=' + str(pathlib_gym_half_cheetah())
    robot = subprocess.run(
        [str(BIN / 'robot'), '--ros-args', '-p', f'checkpoint:={run}/checkpoints/'
         'policy_protagonist.pt', '-p', f"env_options:=['{gym_xml}', "
         "'ctrl_cost_weight=0.05']"], env=ros_env, capture_output=True, text=True, timeout=60)
    assert robot.returncode == 2, robot.stdout + robot.stderr
    assert f'trained on model cheetah.xml sha256 {sha[:12]}' in robot.stderr
    assert 'this robot node was started with half_cheetah.xml sha256' in robot.stderr
    # The run's copy of the model edited after training: evaluate refuses it by name.
    copy.write_text(copy.read_text().replace('gear="90"', 'gear="95"', 1))
    ev = subprocess.run([str(BIN / 'ued-ros'), 'evaluate', str(run), '--episodes', '1'],
                        env=ros_env, capture_output=True, text=True, timeout=120)
    assert ev.returncode == 2
    assert f'trained on model cheetah.xml sha256 {sha[:12]}' in ev.stderr
    assert 'its model file now holds cheetah.xml sha256' in ev.stderr


def pathlib_gym_half_cheetah():
    """Gymnasium's own half_cheetah.xml."""
    from ued_ros.core.env_options import model_path

    return model_path('HalfCheetah-v5')
