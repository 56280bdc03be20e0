"""``ros2 launch ued_ros train.launch.py`` under the real launch system (issue 25).

Needs ros2/launch, ros2/launch_ros and ros2launch (jazzy; no PyPI wheels: docs/LAUNCH.md says
how to build them into the venv) and is skipped without them. The package is found the way
``ros2 launch`` finds an installed one: an ament prefix (made here in the test's directory, as
colcon's install/ has it: the resource marker, share/ued_ros/{params,launch}, the nodes'
executables in lib/ued_ros/) on ``AMENT_PREFIX_PATH``.

- the curriculum killed (SIGKILL) in a running DR graph is respawned with a warning naming it,
  levels keep coming, and the run ends when the protagonist's policy reaches ``total_steps``
  (``ros2 launch`` exits 0);
- a node rejecting its input (a misspelt parameter) stops the launch with one error line
  naming the node and why, and ``ros2 launch`` exits with 1.
"""

import csv
import os
import pathlib
import re
import signal
import subprocess
import time

import pytest

pytest.importorskip('rclpy')
pytest.importorskip('ued_ros_msgs.msg')
for _mod in ('launch', 'launch_ros', 'ros2launch'):
    pytest.importorskip(_mod, reason=f'{_mod} (ros2 jazzy, built from source: docs/LAUNCH.md) '
                        'is not installed')

pytestmark = [pytest.mark.graph, pytest.mark.slow]

from ued_test_helpers import BIN  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parents[2]
NODES = ('simulator', 'policy', 'teacher', 'curriculum', 'recorder', 'deploy', 'robot')
TINY = """\
/**/simulator:
  ros__parameters:
    max_episode_steps: 60
/**/policy:
  ros__parameters:
    total_steps: 700
    max_episode_steps: 60
    eval_interval: 100000
    checkpoint_every: 100000
    sac: {learning_starts: 100, update_interval: 50, updates_per_interval: 5, batch_size: 32,
          buffer_size: 5000}
"""


@pytest.fixture
def launch_env(ros_env, tmp_path):
    """``ros_env`` with an ament prefix holding ued_ros as colcon installs it."""
    if not (BIN / 'ros2').exists():
        pytest.skip('the ros2 command (ros2cli) is not installed in the venv')
    prefix = tmp_path / 'prefix'
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'ued_ros'
    marker.parent.mkdir(parents=True)
    marker.write_text('')
    (prefix / 'share' / 'ued_ros').mkdir()
    (prefix / 'share' / 'ued_ros' / 'params').symlink_to(REPO / 'params')
    (prefix / 'share' / 'ued_ros' / 'launch').mkdir()  # ros2 launch walks it: no dir link
    for launch_file in (REPO / 'launch').glob('*.launch.py'):
        (prefix / 'share' / 'ued_ros' / 'launch' / launch_file.name).symlink_to(launch_file)
    (prefix / 'lib' / 'ued_ros').mkdir(parents=True)
    for exe in NODES:
        (prefix / 'lib' / 'ued_ros' / exe).symlink_to(BIN / exe)
    env = dict(ros_env)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(
        [str(prefix), *filter(None, [env.get('AMENT_PREFIX_PATH', str(BIN.parent))])])
    env['PYTHONUNBUFFERED'] = '1'
    return env


def _launch(env, tmp_path, name, *args):
    log = open(tmp_path / f'{name}.log', 'w')
    proc = subprocess.Popen([str(BIN / 'ros2'), 'launch', 'ued_ros', 'train.launch.py',
                             'env:=Hopper-v5', 'record:=false', f'run_id:={name}',
                             f'run_dir:={tmp_path / name}', *args],
                            env=env, cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    proc.log = tmp_path / f'{name}.log'
    return proc


def _wait_for(proc, pattern, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = re.search(pattern, proc.log.read_text())
        if m:
            return m
        if proc.poll() is not None:
            break
        time.sleep(0.5)
    pytest.fail(f'no {pattern!r} in the launch output:\n{proc.log.read_text()[-4000:]}')


def _finish(proc, timeout):
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(30)
        pytest.fail(f'the launch did not end:\n{proc.log.read_text()[-4000:]}')


def test_killed_curriculum_respawns_and_the_run_finishes(launch_env, tmp_path):
    params = tmp_path / 'tiny.yaml'
    params.write_text(TINY)
    proc = _launch(launch_env, tmp_path, 'kill1', 'algo:=dr', f'params_file:={params}')
    try:
        pid = int(_wait_for(proc, r'\[curriculum-\d+\]: process started with pid \[(\d+)\]',
                            120).group(1))
        _wait_for(proc, r'started stepping', 240)
        killed = time.time()  # teacher_levels.csv's time column is wall time
        os.kill(pid, signal.SIGKILL)
        _wait_for(proc, r'curriculum in /ued/kill1 exited with -9; respawning in 2 s \(1/3\)', 30)
        _wait_for(proc, r'\[curriculum-\d+\]: process started with pid \[(?!%d\])\d+\]' % pid, 30)
        assert _finish(proc, 420) == 0, proc.log.read_text()[-4000:]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    out = proc.log.read_text()
    assert 'protagonist/policy in /ued/kill1/protagonist finished (total_steps reached)' in out
    with open(tmp_path / 'kill1' / 'logs' / 'teacher_levels.csv') as f:
        times = [float(r['time']) for r in csv.DictReader(f)]
    assert any(t > killed for t in times), 'no level assigned after the curriculum respawned'


def test_bad_input_stops_the_launch_with_exit_1(launch_env, tmp_path):
    params = tmp_path / 'typo.yaml'
    params.write_text('/**/teacher:\n  ros__parameters:\n    sed: 1\n')
    proc = _launch(launch_env, tmp_path, 'bad1', 'algo:=dr', f'params_file:={params}')
    assert _finish(proc, 240) == 1, proc.log.read_text()[-4000:]
    out = proc.log.read_text()
    assert "unknown parameter 'sed' for node /ued/bad1/teacher" in out
    assert 'teacher in /ued/bad1 rejected its input (exit 2; its log is above); stopping ' \
           'the launch' in out
