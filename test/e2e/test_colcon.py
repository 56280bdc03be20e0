"""The colcon recipe of docs/TRAINING.md, as written, in a scratch workspace; then the installed train.

Builds ``ued_ros_msgs`` and ``ued_ros`` with colcon against the venv's PyPI ROS wheels (the
workspace's ``src/ued_ros`` is a copy of this checkout's files instead of a clone) and runs the
colcon-installed ``ued-ros train`` for 500 steps at the default scale. About 1-3 minutes on
2 cores, most of it the rosidl build of the messages.
"""

import os
import pathlib
import re
import shutil
import subprocess
import sys

import pytest

pytest.importorskip('ued_ros_msgs.msg')
pytestmark = [pytest.mark.colcon, pytest.mark.e2e, pytest.mark.slow]

REPO = pathlib.Path(__file__).resolve().parents[2]

# docs/TRAINING.md's lines from `cd ~/ws` on, verbatim (the clone is replaced by a copy).
RECIPE = [
    'export AMENT_PREFIX_PATH="$VIRTUAL_ENV" CMAKE_PREFIX_PATH="$VIRTUAL_ENV"',
    'python src/ued_ros/scripts/fix_wheel_cmake.py "$VIRTUAL_ENV"',
    'colcon build --paths src/ued_ros src/ued_ros/msg_schemas',
    'source install/setup.bash',
]
TRAIN = 'install/ued_ros/lib/ued_ros/ued-ros train --steps 500'


def _readme_recipe() -> list[str]:
    text = (REPO / 'docs' / 'TRAINING.md').read_text()
    section = text[text.index('## Jazzy colcon workspace'):]
    block = re.search(r'```bash\n(.*?)```', section, re.S).group(1)
    return [line.strip() for line in block.splitlines()]


def test_recipe_is_the_readme_one():
    lines = _readme_recipe()
    assert lines[0] == 'source .venv/bin/activate'
    assert lines[lines.index('cd ~/ws') + 1:] == [*RECIPE, TRAIN]


def _copy_checkout(dest: pathlib.Path) -> None:
    """Tracked and untracked-but-not-ignored files of this checkout (what a clone would hold)."""
    out = subprocess.run(['git', 'ls-files', '-co', '--exclude-standard', '-z'], cwd=REPO,
                         capture_output=True, check=False)
    if out.returncode != 0:
        pytest.skip('not a git checkout')
    for rel in filter(None, out.stdout.decode().split('\0')):
        src = REPO / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def _installed_files(share: pathlib.Path, top: str) -> set[str]:
    return {str(p.relative_to(share)) for p in (share / top).rglob('*') if p.is_file()}


def _source_files(top: str) -> set[str]:
    return {str(p.relative_to(REPO)) for p in (REPO / top).rglob('*')
            if p.is_file() and '__pycache__' not in p.parts}


def test_colcon_build_and_installed_train(ros_env, tmp_path):
    if shutil.which('colcon', path=str(pathlib.Path(sys.executable).parent)) is None:
        if os.environ.get('CI'):
            pytest.fail('colcon is not in the venv (requirements.txt installs it)')
        pytest.skip('colcon is not installed in the venv (bash scripts/setup.sh installs it)')
    ws = tmp_path / 'ws'
    _copy_checkout(ws / 'src' / 'ued_ros')
    # A fresh shell: no ROS prefix set (the recipe exports it), nothing on PYTHONPATH.
    unset = ('AMENT_PREFIX_PATH', 'CMAKE_PREFIX_PATH', 'COLCON_PREFIX_PATH', 'PYTHONPATH')
    env = {k: v for k, v in ros_env.items() if k not in unset}
    # What `source .venv/bin/activate` does.
    env['VIRTUAL_ENV'] = sys.prefix
    env['PATH'] = str(pathlib.Path(sys.executable).parent) + os.pathsep + env.get('PATH', '')
    probe = ('python -c "import ued_ros, ued_ros_msgs; from ued_ros.cli.train import params_dir; '
             'print(ued_ros.__file__); print(ued_ros_msgs.__file__); print(params_dir())"')
    script = '\n'.join(['set -e', *RECIPE, probe, f'exec {TRAIN}'])
    out = subprocess.run(['bash', '-c', script], cwd=ws, env=env, capture_output=True,
                         text=True, timeout=1200)
    log = out.stdout[-4000:] + out.stderr[-4000:]
    assert out.returncode == 0, log
    assert 'Summary: 2 packages finished' in out.stdout, log

    # The installed package, messages and params are the ones used (not the checkout's).
    install = ws / 'install'
    lines = out.stdout.splitlines()
    i = next(k for k, line in enumerate(lines) if line.endswith('ued_ros/__init__.py'))
    assert lines[i].startswith(str(install / 'ued_ros')), lines[i]
    assert lines[i + 1].startswith(str(install / 'ued_ros_msgs')), lines[i + 1]
    share = install / 'ued_ros' / 'share' / 'ued_ros'
    assert lines[i + 2] == str(share / 'params')
    # Every file under params/ and launch/ is installed, at the same place.
    for top in ('params', 'launch'):
        assert _installed_files(share, top) == _source_files(top), top

    # The run: the run directory and the ROS graph at the start and the end, final steps last.
    run = ws / 'runs' / 'Hopper-v5_dr_s0'
    where = [line for line in lines if line.startswith('run directory ')]
    assert len(where) == 2, log
    for line in where:
        assert str(run) in line
        ns = r'/ued/hopper_v5_dr_s0_[0-9a-f]{6}'
        assert re.search(rf'ROS namespace {ns} \(students {ns}/protagonist\)', line), line
        assert f'ROS_DOMAIN_ID {ros_env["ROS_DOMAIN_ID"]},' in line
        assert 'ROS_AUTOMATIC_DISCOVERY_RANGE LOCALHOST' in line
    assert lines[-1] == where[1]
    progress = [line for line in lines if 'protagonist: ' in line]
    assert 'protagonist: step 500 ' in progress[-1], progress[-3:]
    assert (run / 'checkpoints' / 'policy_protagonist.pt').is_file()
    assert (run / 'logs' / 'protagonist' / 'episodes.csv').is_file()
