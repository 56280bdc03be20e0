"""The smoke sweep end to end: train, transfer-evaluate, report, resume.

A reduced sweep (2 algorithms x 1 env, tiny budget) through ``ued-ros sweep`` (the
``ued_ros.cli.sweep`` module, as a subprocess), on its own ROS domains (150+) with ROS logs in
tmp_path.
"""

import csv
import json
import os
import subprocess
import sys

import pytest

pytest.importorskip('ued_ros_msgs.msg')
pytestmark = [pytest.mark.e2e, pytest.mark.slow]

ALGOS = ('dr', 'plr_robust')
ENV = 'InvertedPendulum-v5'


def _sweep(tmp_path, out, *extra):
    env = dict(os.environ)
    env['ROS_LOG_DIR'] = str(tmp_path / 'ros_logs')
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    if sys.prefix != sys.base_prefix:
        env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    domain = 150 + os.getpid() % 40
    argv = [sys.executable, '-m', 'ued_ros.cli.sweep', '--scale', 'smoke', '--algos',
            ','.join(ALGOS), '--envs', ENV, '--steps', '600', '--out', str(out), '--jobs', '2',
            '--domain-base', str(domain), '--eval-episodes', '3', '--summary-period', '20',
            '--run-timeout', '300', *extra]
    return subprocess.run(argv, env=env, capture_output=True, text=True, timeout=900)


def test_smoke_sweep_trains_evaluates_reports_and_resumes(tmp_path):
    out = tmp_path / 'sweep'
    proc = _sweep(tmp_path, out)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    assert log.count(' done ') == len(ALGOS), log

    runs = {a: out / 'runs' / f'{ENV}_{a}_s0' for a in ALGOS}
    for algo, run in runs.items():
        status = json.loads((run / 'status.json').read_text())
        assert status['exit_code'] == 0
        transfer = json.loads((run / 'transfer.json').read_text())
        assert list(transfer['levels']) == ['default', 'level1', 'level2', 'level3']
        assert all(len(v['returns']) == 3 for v in transfer['levels'].values())
        assert transfer['checkpoint_steps'] >= 600

    report = out / 'report'
    with open(report / 'scores.csv') as f:
        rows = list(csv.DictReader(f))
    cells = {(r['table'], r['env'], r['algo']) for r in rows}
    assert cells == {(t, ENV, a) for t in ('default', 'level1', 'level2', 'level3')
                     for a in ALGOS}
    assert all(int(r['n_rollouts']) == 3 and r['mean'] != '' for r in rows)
    assert max(float(r['mean']) for r in rows if r['table'] == 'default') == pytest.approx(1.0)
    md = (report / 'report.md').read_text()
    for label in ('DR', 'PLR⊥'):
        assert md.count(f'| {label} |') >= 8
    for png in ('learning_curves.png', f'level_trends_{ENV}.png'):
        data = (report / png).read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 10_000
    manifest = json.loads((report / 'manifest.json').read_text())
    assert {r['name'] for r in manifest['runs']} == {f'{ENV}_{a}_s0' for a in ALGOS}
    assert (report / 'configs' / f'{ENV}_dr_s0.params.yaml').is_file()
    sweep = json.loads((out / 'sweep.json').read_text())
    assert {r['status'] for r in sweep['runs']} == {'done'}
    # The sweep checked every run's records (ued-ros check), and so does anyone afterwards.
    assert all('check: records agree' in r['note'] for r in sweep['runs']), sweep['runs']
    check = subprocess.run([sys.executable, '-m', 'ued_ros.cli.main', 'check',
                            *map(str, runs.values())], capture_output=True, text=True,
                           timeout=300)
    print(check.stdout)
    assert check.returncode == 0, check.stdout + check.stderr
    assert check.stdout.count(': records agree') == len(ALGOS), check.stdout

    # Resume: finished runs are skipped; an interrupted one goes on from its checkpoint (here
    # the final one: --resume only finishes it), its directory and records kept.
    (runs['dr'] / 'status.json').write_text(json.dumps({'exit_code': 130}))
    kept = runs['dr'] / 'kept_marker'
    kept.write_text('x')
    proc = _sweep(tmp_path, out)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    assert '(1 already finished)' in log
    assert log.count(' done ') == 1 and f'{ENV}_dr_s0' in log
    assert 'resumed from step 600' in log, log[-3000:]
    assert kept.exists()
    assert json.loads((runs['dr'] / 'status.json').read_text())['exit_code'] == 0
    assert json.loads((runs['dr'] / 'run.json').read_text())['resumes'] == 1
    with open(runs['dr'] / 'logs' / 'protagonist' / 'eval.csv') as f:
        steps = [int(r['step']) for r in csv.DictReader(f)]
    assert steps == sorted(set(steps)) and steps[-1] <= 600

    # Another configuration in the same directory is refused before anything starts.
    proc = _sweep(tmp_path, out, '--seeds', '0', '--steps', '700')
    assert proc.returncode == 2
    assert 'another configuration' in proc.stderr and 'steps is 600, requested 700' in \
        proc.stderr


def test_a_sweep_trains_and_evaluates_on_the_users_own_model(tmp_path):
    """``--env-option xml_file=...``: every run trains on a copy of the user's model (the
    two-actuator hopper of ued_test_helpers), records it, and the transfer evaluation runs
    it; the same command again finds the run finished, an edited model is refused as another
    configuration."""
    from ued_test_helpers import HOPPER2, write_hopper2

    xml = write_hopper2(tmp_path)
    out = tmp_path / 'own'
    own = ('--algos', 'dr', '--envs', 'Hopper-v5', '--steps', '300',
           '--env-option', f'xml_file={xml}')
    proc = _sweep(tmp_path, out, *own)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    run = out / 'runs' / 'Hopper-v5_dr_s0'
    info = json.loads((run / 'run.json').read_text())
    assert info['env_options'] == [f'xml_file={run / "model" / "hopper2.xml"}']
    assert (run / 'model' / 'hopper2.xml').read_text() == HOPPER2
    assert info['model']['source'] == str(xml) and not info['model']['gymnasium_default']
    transfer = json.loads((run / 'transfer.json').read_text())
    assert transfer['model']['sha256'] == info['model']['sha256']
    assert all(len(v['returns']) == 3 for v in transfer['levels'].values())
    proc = _sweep(tmp_path, out, *own)
    assert proc.returncode == 0 and '(1 already finished)' in proc.stdout, proc.stdout[-2000:]
    xml.write_text(HOPPER2.replace('gear="150"', 'gear="160"'))
    proc = _sweep(tmp_path, out, *own)
    assert proc.returncode == 2
    assert 'another configuration' in proc.stderr and 'model is hopper2.xml sha256' in \
        proc.stderr, proc.stderr
