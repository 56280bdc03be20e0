"""`ued-ros train` as a user runs it: a short real run, and bad input rejected cleanly."""

import csv
import json
import subprocess
import sys

import pytest

pytest.importorskip('ued_ros_msgs.msg')
pytestmark = pytest.mark.e2e


def _train(env, *args, timeout=240):
    return subprocess.run([sys.executable, '-m', 'ued_ros.cli.main', 'train', *args],
                          env=env, capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_short_run_writes_a_complete_run_dir(ros_env, tmp_path):
    run = tmp_path / 'run'
    out = _train(ros_env, '--env', 'Hopper-v5', '--algo', 'dr', '--steps', '800',
                 '--scale', 'smoke', '--run-dir', str(run))
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert 'protagonist: step' in out.stdout
    for f in ('params.yaml', 'run.json', 'command.txt', 'status.json',
              'checkpoints/policy_protagonist.pt', 'checkpoints/teacher.pt',
              'logs/protagonist/episodes.csv', 'logs/protagonist/eval.csv',
              'logs/teacher_levels.csv', 'bag/metadata.yaml'):
        assert (run / f).is_file(), f
    assert json.loads((run / 'status.json').read_text())['exit_code'] == 0
    with open(run / 'logs/protagonist/episodes.csv') as f:
        rows = list(csv.DictReader(f))
    assert rows and all(r['origin'] == 'dr' for r in rows if r['level_id'] != '0')
    assert max(int(r['step']) for r in rows) <= 800
    from ued_ros.bag import read_bag

    from ued_test_helpers import run_ns

    topics = {m.topic for m in read_bag(run / 'bag')}
    ns = run_ns(run)
    assert {f'{ns}/level_assignment', f'{ns}/protagonist/episode'} <= topics
    # The same run dir without --resume is refused, and nothing changes.
    before = sorted(p.name for p in run.iterdir())
    again = _train(ros_env, '--env', 'Hopper-v5', '--run-dir', str(run), '--scale', 'smoke')
    assert again.returncode == 2 and 'already exists' in again.stderr
    assert sorted(p.name for p in run.iterdir()) == before


@pytest.mark.parametrize('args, message', [
    (['--env', 'Hoper-v5'], "unknown environment 'Hoper-v5'"),
    (['--algo', 'plr_robst'], "unknown algorithm 'plr_robst'; allowed: accel, clutr, dr"),
    (['--scale', 'huge'], "unknown scale 'huge'"),
    (['--set', 'policy.sac.batchsize=3'], "unknown parameter 'sac.batchsize'"),
    (['--set', 'policy.sac.batch_size=-3'], 'batch_size'),
    (['--set', 'simulator.num_envs=two'], 'num_envs'),
    (['--steps', '0'], '--steps must be >= 1'),
    (['--env-option', 'healthy_z=1'],
     "unknown env option of Hopper-v5 (its constructor keywords) 'healthy_z'; allowed: "
     'ctrl_cost_weight, exclude_current_positions_from_observation, forward_reward_weight, '
     'frame_skip, healthy_angle_range'),
    (['--env-option', 'xml_file=robots/none.xml'], 'no such file'),
    (['--env-option', 'healthy_z_range=0.2'], 'allowed: 2 comma-separated numbers'),
])
def test_bad_input_is_one_clear_error_and_writes_nothing(ros_env, tmp_path, args, message):
    run = tmp_path / 'run'
    out = _train(ros_env, '--run-dir', str(run), '--scale', 'smoke', *args, timeout=120)
    assert out.returncode == 2, out.stdout[-2000:] + out.stderr[-2000:]
    assert message in out.stderr, out.stderr
    assert 'Traceback' not in out.stderr
    assert not run.exists()


def test_malformed_params_file_names_file_and_line(ros_env, tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**/policy:\n  ros__parameters:\n    sac: {batch_size: [1, 2\n')
    run = tmp_path / 'run'
    out = _train(ros_env, '--run-dir', str(run), '--params-file', str(bad), timeout=120)
    assert out.returncode == 2
    assert 'bad.yaml' in out.stderr and 'line' in out.stderr
    assert not run.exists()


# -- the complete bad-input suite of `ued-ros train` -----------------------------------------
# Every case must exit 2 with exactly one `error:` line containing the fragment (the bad value
# and what is allowed), print no traceback, and change nothing on disk: a fresh --run-dir is
# not created, an existing run directory (resume cases) stays byte for byte the same. The cases
# run three at a time (each is a process that imports torch and builds every node once).

def _fabricate_run(run, *, policy=None, teacher=None, run_json=None):
    """A run directory as `ued-ros train` writes it, with hand-made checkpoints."""
    import numpy as np

    from ued_ros.cli.train import RunSpec, build_params
    from ued_ros.core import checkpoint as ckpt
    from ued_ros.core.levels import level_space
    from ued_ros.core.params_files import dump_params
    from ued_ros.core.sac import SACAgent, SACConfig
    from ued_ros.core.teachers.base import make_teacher

    spec = RunSpec(env='Hopper-v5', algo='dr', steps=1000, scale='smoke', run_dir=str(run))
    (run / 'checkpoints').mkdir(parents=True)
    dump_params(build_params(spec, ('protagonist',)), run / 'params.yaml')
    (run / 'run.json').write_text(run_json if run_json is not None else json.dumps(
        {'env': 'Hopper-v5', 'algo': 'dr', 'seed': 0, 'steps': 1000, 'num_envs': 1,
         'scale': 'smoke', 'roles': ['protagonist']}))
    env, obs, act, hidden, steps = {'hopper': ('Hopper-v5', 11, 3, (256, 256), 500),
                                    'cheetah': ('HalfCheetah-v5', 17, 6, (256, 256), 500),
                                    'small_net': ('Hopper-v5', 11, 3, (8, 8), 500)}.get(
        policy, ('Hopper-v5', 11, 3, (256, 256), 500))
    path = run / 'checkpoints' / 'policy_protagonist.pt'
    if policy == 'corrupt':
        path.write_bytes(b'\x80\x04 definitely not torch')
    elif policy is not None:
        agent = SACAgent(obs, -np.ones(act), np.ones(act),
                         SACConfig(hidden_sizes=hidden, buffer_size=4))
        ckpt.save(path, {'env': env, 'role': 'protagonist', 'steps': steps, 'updates_run': 0,
                         'next_eval': 800, 'agent': agent.state_dict()})
    if teacher is not None:
        t = make_teacher(teacher, level_space('Hopper-v5'))
        ckpt.save(run / 'checkpoints' / 'teacher.pt', {'algo': teacher, 'env': 'Hopper-v5',
                                                       'teacher': t.state_dict()})
    return run


def _tree(root):
    import hashlib

    if not root.exists():
        return None
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            if p.is_file() else 'dir' for p in sorted(root.rglob('*'))}


@pytest.mark.slow
def test_complete_bad_input_suite(ros_env, tmp_path):
    import concurrent.futures

    files = tmp_path / 'files'
    files.mkdir()
    (files / 'unknown_key.yaml').write_text(
        '/**/policy:\n  ros__parameters:\n    sac:\n      batchsize: 3\n')
    (files / 'unknown_node.yaml').write_text('/**/polcy:\n  ros__parameters:\n    x: 3\n')
    (files / 'no_ros_parameters.yaml').write_text('/**/teacher:\n  algo: dr\n')
    (files / 'bad_value.yaml').write_text(
        '/**/simulator:\n  ros__parameters:\n    env_0: {gravity: 100.0}\n')
    runs = tmp_path / 'runs'
    runs.mkdir()
    fab = {name: _fabricate_run(runs / name, **kw) for name, kw in {
        'ok': {'policy': 'hopper', 'teacher': 'dr'},
        'corrupt': {'policy': 'corrupt'},
        'cheetah': {'policy': 'cheetah'},
        'small_net': {'policy': 'small_net'},
        'plr_teacher': {'policy': 'hopper', 'teacher': 'plr'},
        'bad_json': {'run_json': '{not json'},
    }.items()}
    (runs / 'not_a_run').mkdir()
    fresh = str(tmp_path / 'fresh')
    f = str(files)
    cases = [
        # fresh run dirs: flags, overrides, params files
        (['--run-dir', fresh, '--set', 'simulator.env_0.gravity=100'],
         'env_0.gravity out of range Min: 4.905, Max: 14.715'),
        (['--run-dir', fresh, '--params-file', f'{f}/bad_value.yaml'],
         'env_0.gravity out of range Min: 4.905, Max: 14.715'),
        (['--run-dir', fresh, '--set', 'policy.sac.batch_size=abc'], "'sac.batch_size' to 'abc'"),
        (['--run-dir', fresh, '--set', 'policy.sac.batch_size'],
         'must look like node.param=value'),
        (['--run-dir', fresh, '--set', 'polcy.sac.batch_size=3'],
         "unknown node 'polcy'; allowed: simulator, policy"),
        (['--run-dir', fresh, '--set', 'teacher.algo_config.capacity=7'],
         "unknown parameter 'algo_config.capacity' for node /ued/hopper_v5_dr_s0_"),
        (['--run-dir', fresh, '--params-file', f'{f}/unknown_key.yaml'],
         "unknown_key.yaml': unknown parameter 'sac.batchsize'"),
        (['--run-dir', fresh, '--params-file', f'{f}/unknown_node.yaml'],
         "unknown_node.yaml': node key '/**/polcy' matches no ued_ros node"),
        (['--run-dir', fresh, '--params-file', f'{f}/no_ros_parameters.yaml'],
         # rcl's rule: a key under a node name that is not ros__parameters is a namespace level
         "no_ros_parameters.yaml' (line 2): node '/**/teacher/algo': expected exactly one key"),
        (['--run-dir', fresh, '--params-file', f'{f}/missing.yaml'], "missing.yaml' does not"),
        (['--run-dir', fresh, '--num-envs', '0'], '--num-envs must be >= 1'),
        (['--run-dir', fresh, '--env', 'Hopper-v5', '--max-restarts', '-1'],
         '--max-restarts must be >= 0'),
        # existing run directories
        (['--run-dir', str(fab['ok'])], 'already exists; pass --resume'),
        (['--run-dir', str(runs / 'not_a_run'), '--resume'], 'is not a run directory'),
        (['--run-dir', str(fab['bad_json']), '--resume'], 'run.json'),
        (['--run-dir', str(fab['ok']), '--resume', '--env', 'HalfCheetah-v5'],
         "--env 'HalfCheetah-v5' differs from the run being resumed ('Hopper-v5'"),
        (['--run-dir', str(fab['ok']), '--resume', '--set', 'policy.eval_interval=5'],
         '--params-file and --set are not allowed'),
        (['--run-dir', str(fab['ok']), '--resume', '--steps', '400'],
         'is already at step 500; allowed: --steps larger than that (got 400)'),
        (['--run-dir', str(fab['corrupt']), '--resume'], 'is corrupt or unsafe'),
        (['--run-dir', str(fab['cheetah']), '--resume'], "is for env 'HalfCheetah-v5'"),
        (['--run-dir', str(fab['small_net']), '--resume'],
         'hidden_sizes is [8, 8] in the checkpoint but [256, 256]'),
        (['--run-dir', str(fab['plr_teacher']), '--resume'], "is for algo 'plr' env"),
    ]
    before = {p.name: _tree(p) for p in runs.iterdir()}
    with concurrent.futures.ThreadPoolExecutor(max_workers=3) as pool:
        outs = list(pool.map(lambda c: _train(ros_env, '--scale', 'smoke', *c[0], timeout=240),
                             cases))
    failures = []
    for (args, fragment), out in zip(cases, outs):
        errors = [line for line in out.stderr.splitlines() if line.startswith('error:')]
        if not (out.returncode == 2 and len(errors) == 1 and fragment in errors[0]
                and 'Traceback' not in out.stderr + out.stdout):
            failures.append(f'{args}: rc {out.returncode}\n{out.stderr[-1500:]}')
    assert not failures, '\n\n'.join(failures)
    assert not (tmp_path / 'fresh').exists()
    assert {p.name: _tree(p) for p in runs.iterdir()} == before, 'a rejected run changed files'
