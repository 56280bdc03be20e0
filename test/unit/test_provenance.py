"""Provenance: git commit and dirty flag, package versions, host CPU; report warnings."""

import json
import shutil
import subprocess

import pytest

from ued_ros.analysis import runs as RU
from ued_ros.core import provenance as P

needs_git = pytest.mark.skipif(shutil.which('git') is None, reason='no git on PATH')


def _git(repo, *args):
    subprocess.run(['git', '-C', str(repo), *args], check=True, capture_output=True)


@needs_git
def test_git_info_of_a_checkout_clean_and_dirty(tmp_path):
    repo = tmp_path / 'repo'
    repo.mkdir()
    _git(repo, 'init', '-q')
    (repo / 'a.py').write_text('x = 1\n')
    _git(repo, 'add', 'a.py')
    _git(repo, '-c', 'user.name=t', '-c', 'user.email=t@example.invalid', 'commit', '-qm', 'c')
    head = subprocess.run(['git', '-C', str(repo), 'rev-parse', 'HEAD'], check=True,
                          capture_output=True, text=True).stdout.strip()
    info = P.git_info(repo)
    assert info['commit'] == head and info['dirty'] is False and 'error' not in info
    (repo / 'untracked.txt').write_text('run output\n')       # untracked: still clean
    assert P.git_info(repo)['dirty'] is False
    (repo / 'a.py').write_text('x = 2\n')
    info = P.git_info(repo)
    assert info['dirty'] is True and info['commit'] == head
    assert P.commit_of({'git': info}) == f'{head}+dirty'
    # A directory inside the checkout is not its top: unknown, with the reason.
    (repo / 'sub').mkdir()
    inner = P.git_info(repo / 'sub')
    assert inner['commit'] == P.UNKNOWN and 'not the top of a git checkout' in inner['error']


def test_git_info_outside_a_checkout_is_unknown_with_a_reason(tmp_path):
    info = P.git_info(tmp_path)
    assert info['commit'] == P.UNKNOWN and info['dirty'] == P.UNKNOWN and info['error']
    assert P.commit_of({'git': info}) == P.UNKNOWN


def test_collect_has_versions_cpu_and_is_json():
    prov = P.collect()
    assert set(prov) == {'created', 'git', 'packages', 'host'}
    assert set(P.PACKAGES) == set(prov['packages'])
    assert {'torch', 'mujoco', 'gymnasium', 'rclpy', 'numpy', 'rosbags'} <= set(P.PACKAGES)
    import numpy

    assert prov['packages']['numpy'] == numpy.__version__
    assert prov['host']['cpu'] and prov['host']['cpu_count'] >= 1
    assert json.loads(json.dumps(prov)) == prov
    assert P.package_versions(['no-such-dist-for-ued-ros']) == {
        'no-such-dist-for-ued-ros': 'not installed'}


def test_summary_line():
    prov = {'git': {'commit': 'a' * 40, 'dirty': True}, 'packages': {'torch': '2.13.0'},
            'host': {'cpu': 'Some CPU', 'cpu_count': 2}}
    assert P.summary(prov) == 'commit aaaaaaaaaaaa (dirty), torch 2.13.0; Some CPU x2'
    assert P.summary(None) == 'no provenance recorded'


def _run(root, name, commit, dirty=False, resumed=None):
    run = root / name
    run.mkdir(parents=True)
    info = {'env': 'Hopper-v5', 'algo': name, 'seed': 0, 'steps': 10, 'roles': ['protagonist']}
    if commit is not None:
        info['provenance'] = {'git': {'commit': commit, 'dirty': dirty},
                              'packages': {'torch': '2.13.0'}, 'host': {'cpu': 'X'}}
    if resumed:
        info['resume_provenance'] = [{'git': {'commit': resumed, 'dirty': False}}]
    (run / 'run.json').write_text(json.dumps(info))
    return RU.load_run(run)


def test_report_warns_when_runs_come_from_different_commits(tmp_path):
    a, b = 'a' * 40, 'b' * 40
    same = [_run(tmp_path / 's', 'dr', a), _run(tmp_path / 's', 'plr', a)]
    lines, warnings = RU.provenance_lines(same)
    assert warnings == [] and lines[0].startswith('Hopper-v5_dr_s0: commit aaaaaaaaaaaa')
    mixed = same + [_run(tmp_path / 'm', 'accel', b)]
    _, warnings = RU.provenance_lines(mixed)
    assert len(warnings) == 1 and '2 different commits' in warnings[0]
    assert 'bbbbbbbbbbbb: Hopper-v5_accel_s0' in warnings[0]
    # A resume from another commit, a run without provenance, a dirty checkout.
    resumed = _run(tmp_path / 'r', 'dr', a, resumed=b)
    assert resumed.commits == (a, b)
    assert '2 different commits' in RU.provenance_lines([resumed])[1][0]
    legacy = _run(tmp_path / 'l', 'dr', None)
    assert legacy.commits == ('unknown',)
    assert 'unknown: Hopper-v5_dr_s0' in RU.provenance_lines([same[0], legacy])[1][0]
    dirty = _run(tmp_path / 'd', 'plr', a, dirty=True)
    _, warnings = RU.provenance_lines([same[0], dirty])
    assert len(warnings) == 1 and 'dirty' in warnings[0] and 'Hopper-v5_plr_s0' in warnings[0]


def test_train_run_json_records_provenance_and_params(tmp_path, monkeypatch):
    """The run.json that ``train`` writes (launch stubbed out) has provenance and params."""
    from ued_ros.cli import train as T

    monkeypatch.setattr(T, 'preflight', lambda *a, **k: None)
    monkeypatch.setattr(T, '_launch', lambda *a, **k: {})
    monkeypatch.setattr(T, '_supervise', lambda *a, **k: 0)
    run = tmp_path / 'run'
    spec = T.RunSpec(env='InvertedPendulum-v5', algo='dr', steps=50, scale='smoke',
                     run_dir=str(run), record=False)
    assert T.train(spec) == 0
    info = json.loads((run / 'run.json').read_text())
    assert info['provenance']['git']['commit'] == P.git_info()['commit']
    assert info['provenance']['packages'] == P.package_versions()
    assert info['params'] == json.loads(json.dumps(T.load_params_file(run / 'params.yaml')))
    assert T.train(T.RunSpec(run_dir=str(run), resume=True, steps=80)) == 0
    info2 = json.loads((run / 'run.json').read_text())
    assert info2['provenance'] == info['provenance'] and len(info2['resume_provenance']) == 1
    assert info2['resumes'] == 1


def test_training_seconds_sum_over_attempts_a_killed_one_to_its_last_record(tmp_path):
    # Started 10:00:00, killed (no status.json), resumed 11:00:00, finished in 500 s. The first
    # attempt logged its last episode at 10:40:00 and evaluated at 10:41:40 (2,500 s after its
    # start), so it trained 2,500 s; the resume logged from 11:00:10: 2,500 + 500 = 3,000 s.
    run = tmp_path / 'Hopper-v5_dr_s0'
    logs = run / 'logs' / 'protagonist'
    logs.mkdir(parents=True)
    start, resume = '2026-12-24T10:00:00+0000', '2026-12-24T11:00:00+0000'
    t0 = 1798106400.0  # 2026-12-24T10:00:00Z
    info = {'env': 'Hopper-v5', 'algo': 'dr', 'seed': 0, 'steps': 10, 'roles': ['protagonist'],
            'provenance': {'created': start, 'git': {'commit': 'a' * 40, 'dirty': False}}}
    (run / 'run.json').write_text(json.dumps(info))
    (logs / 'episodes.csv').write_text(
        'step,time,return\n'
        f'10,{t0 + 30},1.0\n20,{t0 + 2400},2.0\n'
        f'15,{t0 + 3610},1.5\n25,{t0 + 3900},2.5\n')
    (logs / 'eval.csv').write_text(f'step,time,mean_return\n20,{t0 + 2500},3.0\n')
    first = RU.load_run(run)
    assert first.attempt_starts == (t0,)
    assert first.training_seconds == 3900.0  # one attempt, still running: to its last record
    info['resume_provenance'] = [{'created': resume, 'git': {'commit': 'a' * 40}}]
    (run / 'run.json').write_text(json.dumps(info))
    (run / 'status.json').write_text(json.dumps({'exit_code': 0, 'seconds': 500.0}))
    r = RU.load_run(run)
    assert r.attempt_starts == (t0, t0 + 3600)
    assert r.training_seconds == 2500.0 + 500.0
    # killed again during a second resume that has logged nothing yet: the two attempts
    info['resume_provenance'].append({'created': '2026-12-24T12:00:00+0000'})
    (run / 'run.json').write_text(json.dumps(info))
    (run / 'status.json').unlink()
    assert RU.load_run(run).training_seconds == 2500.0 + 300.0
    (run / 'status.json').write_text(json.dumps({'exit_code': 0, 'seconds': 500.0}))
    del info['resume_provenance'][1]
    # a run from before provenance stamps: status.json alone
    del info['provenance'], info['resume_provenance']
    (run / 'run.json').write_text(json.dumps(info))
    assert RU.load_run(run).training_seconds == 500.0
