"""Bad input to the node console scripts and to ``ued-ros evaluate``: one clear error, nothing
written.

Every node case is a real process (``python -m ued_ros.ros.<node> --ros-args ...``, exactly
as the console scripts run) that must exit with code 2, print exactly one ``error:`` line that
names the bad value and what is allowed (the expected fragment), print no traceback, and leave
the watched folder (where its checkpoint, logs and bag would go) byte for byte as it was. They
run three at a time. ``ued-ros evaluate`` runs in-process (same ``main``, same exit code). The
``ued-ros train`` cases are in test/e2e/test_train_cli.py.
"""

import concurrent.futures
import hashlib
import subprocess
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.graph

CORRUPT = b'not a checkpoint at all'


def _fabricate(watch):
    """A run-dir-like folder: an existing bag, a corrupt and a HalfCheetah policy checkpoint."""
    from ued_ros.core import checkpoint as ckpt
    from ued_ros.core.sac import SACAgent, SACConfig

    (watch / 'bag').mkdir(parents=True)
    (watch / 'bag' / 'metadata.yaml').write_text('kept: true\n')
    (watch / 'corrupt.pt').write_bytes(CORRUPT)
    agent = SACAgent(17, -np.ones(6), np.ones(6), SACConfig(hidden_sizes=(8, 8), buffer_size=4))
    ckpt.save(watch / 'cheetah.pt', {'env': 'HalfCheetah-v5', 'role': 'protagonist',
                                     'steps': 10, 'updates_run': 0, 'next_eval': 0,
                                     'agent': agent.state_dict()})
    agent = SACAgent(11, -np.ones(3), np.ones(3), SACConfig(hidden_sizes=(8, 8), buffer_size=4))
    ckpt.save(watch / 'small_net.pt', {'env': 'Hopper-v5', 'role': 'protagonist',
                                       'steps': 10, 'updates_run': 0, 'next_eval': 0,
                                       'agent': agent.state_dict()})
    from ued_ros.core.levels import level_space
    from ued_ros.core.teachers.base import make_teacher

    teacher = make_teacher('plr', level_space('Hopper-v5'))
    ckpt.save(watch / 'plr.pt', {'algo': 'plr', 'env': 'Hopper-v5',
                                 'teacher': teacher.state_dict()})
    (watch / 'malformed.yaml').write_text('/**/teacher:\n  ros__parameters:\n    algo: [dr\n')
    (watch / 'unknown_key.yaml').write_text(
        '/**/policy:\n  ros__parameters:\n    sac:\n      batchsize: 3\n')


def _cases(w):
    pol = ['-p', f'log_dir:={w}/logs', '-p', f'checkpoint_path:={w}/new.pt']
    sim = ['-p', 'initial_level_timeout_s:=0.5']
    return [
        ('teacher', ['-p', 'algo:=nope'],
         "unknown algorithm 'nope'; allowed: accel, clutr, dr, paired, plr, plr_robust, "
         'repaired, sfl'),
        ('teacher', ['-p', 'algo:=plr', '-p', 'algo_config.replay_prob:=1.5'], 'replay_prob'),
        ('teacher', ['-p', 'algo:=sfl', '-p', 'algo_config.buffer_prob:=1.5'],
         'SFLConfig.buffer_prob = 1.5 is not allowed; allowed: a number in [0, 1]'),
        ('teacher', ['-p', 'algo:=sfl', '-p', 'algo_config.outcome:=regret'],
         "SFLConfig.outcome = 'regret' is not allowed; allowed: auto, survival, threshold, "
         'variance'),
        ('teacher', ['-p', 'algo:=dr', '-p', f'checkpoint_path:={w}/plr.pt', '-p',
                     'resume:=true'], "is for algo 'plr'"),
        ('teacher', ['--params-file', f'{w}/malformed.yaml'], 'malformed.yaml'),
        ('teacher', ['-p', 'algo:=[dr'], 'not a valid parameter override'),
        ('simulator', sim + ['-p', 'env_0.gravity:=100.0'], 'Min: 4.905, Max: 14.715'),
        ('simulator', sim + ['-p', 'num_envs:=two'], "'num_envs' to 'two' of type 'STRING'"),
        ('simulator', sim + ['-p', 'num_envs:=0'], 'num_envs must be >= 1'),
        ('simulator', sim + ['-p', 'env:=Hoper-v5'], "unknown environment 'Hoper-v5'"),
        ('simulator', sim + ['-p', 'env_7.gravity:=9.0'], "unknown parameter 'env_7.gravity'"),
        ('policy', pol + ['-p', 'sac.batch_size:=-3'], 'batch_size = -3'),
        ('policy', pol + ['--params-file', f'{w}/unknown_key.yaml'],
         "unknown_key.yaml' or -p arguments: unknown parameter 'sac.batchsize'"),
        ('policy', ['-p', f'checkpoint_path:={w}/corrupt.pt', '-p', 'resume:=true',
                    '-p', f'log_dir:={w}/logs'], 'corrupt or unsafe'),
        ('policy', ['-p', f'checkpoint_path:={w}/cheetah.pt', '-p', 'resume:=true'],
         "is for env 'HalfCheetah-v5'"),
        ('policy', ['-p', f'checkpoint_path:={w}/small_net.pt', '-p', 'resume:=true'],
         'hidden_sizes is [8, 8] in the checkpoint but [256, 256]'),
        ('curriculum', ['-p', 'set_timeout_s:=abc'], "'set_timeout_s' to 'abc'"),
        ('recorder', ['-p', 'storage:=rosbag1', '-p', f'bag_path:={w}/b2'],
         "unknown bag storage 'rosbag1'; allowed: mcap, sqlite3"),
        ('recorder', ['-p', f'bag_path:={w}/bag'], 'already exists'),
    ]


def _evaluate_cases(w):
    return [
        (['evaluate', f'{w}/cheetah.pt', '--level', 'level9'],
         "unknown evaluation level of HalfCheetah-v5 'level9'; allowed: default, level1"),
        (['evaluate', f'{w}/cheetah.pt', '--set', 'gravity=100'],
         "'gravity' = 100 is outside the allowed range [4.905, 14.715]"),
        (['evaluate', f'{w}/cheetah.pt', '--set', 'gravty=9'], "'gravty'; allowed: action_delay, action_noise_std, damping_scale, friction_scale, "
         'gear_scale, gravity'),
        (['evaluate', f'{w}/corrupt.pt'], 'corrupt or unsafe'),
        (['evaluate', f'{w}/missing_run'], 'does not exist; allowed: a run directory'),
    ]


def _snapshot(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            if p.is_file() else 'dir' for p in sorted(root.rglob('*'))}


def _run(argv, env):
    return subprocess.run(argv, env=env, capture_output=True, text=True, timeout=240)


def _check(code, stdout, stderr, fragment):
    errors = [line for line in stderr.splitlines() if line.startswith('error:')]
    assert code == 2, stdout[-1500:] + stderr[-1500:]
    assert len(errors) == 1 and fragment in errors[0], stderr
    assert 'Traceback' not in stderr + stdout
    return errors[0]


def test_bad_evaluate_input_is_one_clear_error(tmp_path, capsys):
    from ued_ros.cli.main import main

    watch = tmp_path / 'watch'
    _fabricate(watch)
    before = _snapshot(watch)
    for argv, fragment in _evaluate_cases(watch):
        code = main(argv)
        out = capsys.readouterr()
        _check(code, out.out, out.err, fragment)
    assert _snapshot(watch) == before


@pytest.mark.slow
def test_bad_node_input_is_one_clear_error_and_writes_nothing(ros_env, tmp_path):
    watch = tmp_path / 'watch'
    _fabricate(watch)
    before = _snapshot(watch)
    cases = _cases(watch)
    jobs = [([sys.executable, '-m', f'ued_ros.ros.{node}_node', '--ros-args', *args], frag)
            for node, args, frag in cases]
    with concurrent.futures.ThreadPoolExecutor(max_workers=3) as pool:
        results = list(pool.map(lambda job: _run(job[0], ros_env), jobs))
    failures = []
    lines = []
    for (argv, frag), out in zip(jobs, results):
        try:
            lines.append(_check(out.returncode, out.stdout, out.stderr, frag))
        except AssertionError as exc:
            failures.append(f'{" ".join(argv[2:])}: {exc}')
    assert not failures, '\n\n'.join(failures)
    assert _snapshot(watch) == before, 'a rejected start changed files on disk'
    print(f'\n{len(lines)} bad inputs rejected cleanly:\n' + '\n'.join(lines))
