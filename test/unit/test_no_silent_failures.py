"""Nothing fails silently: import errors, teacher registration, score exceptions, CI skips."""

import os
import pathlib
import subprocess
import sys
import textwrap

import pytest

import ued_ros.cli
from ued_ros.cli import main as cli_main
from ued_ros.core.levels import level_space
from ued_ros.core.teachers import algorithm_names, make_teacher
from ued_ros.core.teachers.base import EpisodeOutcome

REPO = pathlib.Path(__file__).resolve().parents[2]


@pytest.mark.parametrize('name', ['evaluate', 'robustness', 'report', 'sweep', 'bench'])
def test_a_subcommand_that_cannot_be_imported_raises_its_import_error(monkeypatch, name):
    monkeypatch.delattr(ued_ros.cli, name, raising=False)
    monkeypatch.setitem(sys.modules, f'ued_ros.cli.{name}', None)
    with pytest.raises(ImportError, match=rf'ued_ros\.cli\.{name}'):
        cli_main.build_parser()
    with pytest.raises(ImportError, match=rf'ued_ros\.cli\.{name}'):
        cli_main.main([name, '--help'])


def test_every_subcommand_is_registered():
    sub = next(a for a in cli_main.build_parser()._actions if a.dest == 'command')
    assert {'train', 'evaluate', 'robustness', 'report', 'sweep', 'bench'} <= set(sub.choices)


def test_every_teacher_is_registered():
    assert set(algorithm_names()) == {'dr', 'plr', 'plr_robust', 'accel', 'paired',
                                      'repaired', 'clutr', 'sfl'}


def test_a_teacher_module_that_fails_to_import_fails_the_package_import():
    code = ("import sys; sys.modules['ued_ros.core.teachers.ppo'] = None; "
            'import ued_ros.core.teachers')
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          cwd=REPO, timeout=120)
    assert done.returncode != 0
    assert 'ModuleNotFoundError: import of ued_ros.core.teachers.ppo halted' in done.stderr


def _plr_with_one_proposal():
    space = level_space('Hopper-v5')
    teacher = make_teacher('plr', space, seed=0, config_overrides={'capacity': 4})
    p = teacher.propose('protagonist', 0)
    fields = dict(level_id=p.level_id, level=p.level, role='protagonist', slot=0,
                  episode_return=1.0, length=5, terminated=False, learn=p.learn,
                  l1_value_loss=0.5, positive_value_loss=0.25, mean_value=1.0)
    return teacher, fields


def test_a_score_function_that_raises_propagates():
    teacher, fields = _plr_with_one_proposal()

    def broken(outcome, ctx):
        raise ValueError('score function broke')

    teacher._score = broken
    with pytest.raises(ValueError, match='score function broke'):
        teacher.observe(EpisodeOutcome(**fields))
    assert teacher.counts['ignored'] == 0


def test_a_malformed_outcome_raises_instead_of_scoring_nan():
    teacher, fields = _plr_with_one_proposal()
    with pytest.raises(TypeError):
        teacher.observe(EpisodeOutcome(**{**fields, 'l1_value_loss': None}))
    assert teacher.counts['ignored'] == 0


def test_a_nan_score_value_is_still_ignored_with_an_event():
    teacher, fields = _plr_with_one_proposal()
    events = teacher.observe(EpisodeOutcome(**{**fields, 'l1_value_loss': float('nan')}))
    assert [e.kind for e in events] == ['ignored'] and 'unscored' in events[0].detail


# ------------------------------------------------------------------ CI: fail, do not skip
_SKIPPING = '''
import sys

import pytest

sys.modules['ued_ros_msgs'] = None  # as if the interface package was never built
{where}


def test_needs_ros():
    {inside}
    assert True


def test_other_skips_stay_skips():
    pytest.importorskip('no_such_module_for_ued_ros_tests')
'''


@pytest.mark.parametrize('where, inside', [
    ("pytest.importorskip('ued_ros_msgs.msg')", 'pass'),
    ('', "pytest.importorskip('ued_ros_msgs.msg')"),
])
@pytest.mark.parametrize('ci', ['true', ''])
def test_missing_ros_messages_fail_in_ci_and_skip_elsewhere(tmp_path, where, inside, ci):
    (tmp_path / 'test_x.py').write_text(textwrap.dedent(_SKIPPING.format(where=where,
                                                                         inside=inside)))
    env = {**os.environ, 'CI': ci, 'PYTHONPATH': str(REPO / 'test')}
    done = subprocess.run([sys.executable, '-m', 'pytest', '-q', '-p', 'ci_required',
                           '-p', 'no:cacheprovider', '-o', 'addopts=', '--rootdir',
                           str(tmp_path), str(tmp_path / 'test_x.py')],
                          capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120)
    out = done.stdout + done.stderr
    if ci:
        assert done.returncode != 0, out
        assert 'in CI the ROS tests must run, not skip' in out, out
        assert "could not import 'ued_ros_msgs.msg'" in out, out
        if not where:  # the other test ran: its unrelated skip stays a skip
            assert '1 failed' in out and '1 skipped' in out, out
    else:  # 5: the module skipped, so no test was collected
        assert done.returncode == (5 if where else 0), out
        assert 'failed' not in out and 'error' not in out.lower(), out
        assert ('1 skipped' if where else '2 skipped') in out, out


@pytest.mark.parametrize('module', ['mujoco', 'gymnasium'])
@pytest.mark.parametrize('ci', ['true', ''])
def test_missing_mujoco_or_gymnasium_fails_in_ci_and_skips_elsewhere(tmp_path, module, ci):
    (tmp_path / 'test_z.py').write_text(
        f"import sys\n\nimport pytest\n\nsys.modules['{module}'] = None\n\n\n"
        f"def test_needs_mujoco():\n    pytest.importorskip('{module}')\n")
    env = {**os.environ, 'CI': ci, 'PYTHONPATH': str(REPO / 'test')}
    done = subprocess.run([sys.executable, '-m', 'pytest', '-q', '-p', 'ci_required',
                           '-p', 'no:cacheprovider', '-o', 'addopts=', '--rootdir',
                           str(tmp_path), str(tmp_path / 'test_z.py')],
                          capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120)
    out = done.stdout + done.stderr
    if ci:
        assert done.returncode == 1 and '1 failed' in out, out
        assert 'in CI the MuJoCo tests must run, not skip' in out, out
    else:
        assert done.returncode == 0 and '1 skipped' in out and 'failed' not in out, out


def test_a_conftest_skipping_for_missing_ros_messages_fails_in_ci(tmp_path):
    sub = tmp_path / 'faults'
    sub.mkdir()
    (sub / 'conftest.py').write_text("import sys\n\nimport pytest\n\n"
                                     "sys.modules['ued_ros_msgs'] = None\n"
                                     "pytest.importorskip('ued_ros_msgs.msg')\n")
    (sub / 'test_y.py').write_text('def test_y():\n    pass\n')
    env = {**os.environ, 'CI': 'true', 'PYTHONPATH': str(REPO / 'test')}
    done = subprocess.run([sys.executable, '-m', 'pytest', '-q', '-p', 'ci_required',
                           '-p', 'no:cacheprovider', '-o', 'addopts=', '--rootdir',
                           str(tmp_path), str(tmp_path)],
                          capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120)
    out = done.stdout + done.stderr
    assert done.returncode != 0 and 'in CI the ROS tests must run, not skip' in out, out


def test_bench_without_stable_baselines3_stops_before_measuring(monkeypatch, capsys):
    # The replay and train sections (and the learning bench's sb3 variant) measure against
    # SB3: without it the run must stop at once with the install line, not after the other
    # sections have run for half an hour.
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, 'find_spec',
                        lambda name, *a: None if name == 'stable_baselines3' else real(name, *a))
    for argv in (['--only', 'roofline,train'], ['--learning', '--envs', 'Hopper-v5']):
        with pytest.raises(SystemExit) as e:
            cli_main.main(['bench', *argv])
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert 'needs stable-baselines3' in err and 'requirements-bench.txt' in err


def test_bench_refuses_an_unknown_section(capsys):
    with pytest.raises(SystemExit) as e:
        cli_main.main(['bench', '--only', 'train,bogus'])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "unknown section(s) 'bogus'" in err and 'allowed: replay, roofline' in err


def test_a_node_process_hung_in_finalization_still_exits_with_its_code():
    """After ``exit_after`` the process ends with its own code, never in finalization.

    A global whose finalizer never returns stands in for the Fast DDS handle that once hung
    after the timer thread was gone (CI: a bad-input exit, code 2, ended by faulthandler's 1;
    without the ``atexit`` exit this script ends so, with 1, at 32 s).
    """
    script = textwrap.dedent('''
        import time
        from ued_ros.ros.common import exit_after

        class Hangs:
            def __del__(self, sleep=time.sleep):  # module globals are gone by then
                sleep(60)

        KEEP = Hangs()
        exit_after(30.0, 2)
        raise SystemExit(2)
    ''')
    t = __import__('time').monotonic()
    proc = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                          timeout=25, cwd=pathlib.Path(ued_ros.cli.__file__).parents[2])
    assert proc.returncode == 2, proc.stderr
    assert __import__('time').monotonic() - t < 20


def test_a_node_that_crashes_still_exits_with_1_and_its_traceback(tmp_path):
    """The exit before finalization keeps a crash a crash: code 1 (the supervisor restarts)."""
    script = textwrap.dedent('''
        from ued_ros.ros.common import spin_nodes

        def make_nodes():
            raise RuntimeError('boom in a constructor')

        raise SystemExit(spin_nodes(make_nodes, ['node'], '-p arguments'))
    ''')
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_DOMAIN_ID': '93',
           'ROS_LOG_DIR': str(tmp_path)}
    proc = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                          timeout=60, env=env, cwd=pathlib.Path(ued_ros.cli.__file__).parents[2])
    assert proc.returncode == 1, proc.stderr
    assert 'RuntimeError: boom in a constructor' in proc.stderr
