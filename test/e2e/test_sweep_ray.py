"""``ued-ros sweep --backend ray`` on a real two-node Ray cluster on this machine.

The head and one worker node each run inside a network namespace of their own (``NetnsLab``:
10.223.0.0/24, names with ``h23``), joined by one veth pair: Ray binds to the machine's own
interface even when told 127.0.0.1, so its nodes only run where no other address can see them.
Each node has 1 CPU, so composed smoke runs (1 CPU each) spread one per node. The sweep driver
runs in the head's namespace. Every process in the two namespaces was started by this module;
at the end all of them are stopped by PID (never ``ray stop``, which kills every Ray process on
the machine) and the namespaces deleted, also on failure.

1. Smoke sweep over both nodes, Ctrl-C (SIGINT) to the driver while both nodes train: every
   task is cancelled (no train process left on either node); the rerun resumes the runs from
   their checkpoints and finishes; ``ued-ros report`` counts each run once; a third invocation
   has nothing left to do.
2. A run that fails for its own reasons (an invalid PLR temperature) is reported with its log
   tail after one attempt (not retried).
3. Node loss, ``--storage none``: every process of the worker node is SIGKILLed while its run
   trains past a checkpoint; Ray retries the task on the head, which resumes it from the
   ledger's last checkpoint; each run finishes once, its episode log has no step twice, and
   the report counts each run once.
"""

import csv
import json
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

import pytest

from netns_helpers import NetnsLab

pytest.importorskip('ued_ros_msgs.msg')
pytest.importorskip('ray')
pytestmark = [pytest.mark.e2e, pytest.mark.slow]

SUBNET = '10.223.0'
PORT = 6379  # inside the namespaces: nothing else listens there
HEAD, WORKER = f'{SUBNET}.1', f'{SUBNET}.2'
ENV = 'InvertedPendulum-v5'
RAY = str(pathlib.Path(sys.executable).with_name('ray'))
# Quick detection of a dead node (a killed raylet refuses connections at once).
RAY_ENV = {'RAY_health_check_period_ms': '1000', 'RAY_health_check_failure_threshold': '5',
           'RAY_health_check_initial_delay_ms': '1000', 'RAY_USAGE_STATS_ENABLED': '0'}


def _kill_all(lab, k, sig=signal.SIGKILL):
    """Signal every process of namespace ``k`` until none is left; return how many there were."""
    seen = set()
    for _ in range(50):
        pids = [p for p in lab.pids(k) if p != os.getpid()]
        if not pids:
            break
        for pid in pids:
            seen.add(pid)
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        time.sleep(0.2)
    return len(seen)


def _cmdline(pid):
    try:
        return pathlib.Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
    except OSError:
        return []


def _trains(lab, k):
    """Run dirs of the ``ued-ros train`` processes running in namespace ``k``."""
    out = set()
    for pid in lab.pids(k):
        argv = [a.decode(errors='replace') for a in _cmdline(pid)]
        if 'train' in argv and '--run-dir' in argv and 'ued_ros.cli.main' in argv:
            out.add(argv[argv.index('--run-dir') + 1])
    return out


@pytest.fixture(scope='module')
def cluster(tmp_path_factory):
    """A head (namespace 0) and a worker (namespace 1), 1 CPU each; stopped by PID after."""
    lab = NetnsLab(2, tag='h23', subnet=SUBNET)
    temp = tempfile.mkdtemp(prefix='rh23')  # short: Ray's socket paths must fit 107 bytes
    base = tmp_path_factory.mktemp('raylogs')
    env = dict(os.environ, **RAY_ENV, ROS_LOG_DIR=str(base / 'ros_logs'),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    if sys.prefix != sys.base_prefix:
        env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    env.pop('ROS_DOMAIN_ID', None)
    common = ['--num-cpus=1', '--disable-usage-stats', '--object-store-memory=150000000']
    try:
        try:
            lab.create()
        except (RuntimeError, OSError) as exc:
            pytest.fail(f'cannot make network namespaces (needs root and ip netns): {exc}')
        t = time.monotonic()
        head = subprocess.run([*lab.exec_prefix(0), RAY, 'start', '--head',
                               f'--node-ip-address={HEAD}', f'--port={PORT}',
                               '--include-dashboard=false', f'--temp-dir={temp}', *common],
                              env=env, capture_output=True, text=True, timeout=180)
        assert head.returncode == 0, head.stdout + head.stderr

        def start_worker():
            w = subprocess.run([*lab.exec_prefix(1), RAY, 'start', f'--address={HEAD}:{PORT}',
                                f'--node-ip-address={WORKER}', *common], env=env,
                               capture_output=True, text=True, timeout=180)
            assert w.returncode == 0, w.stdout + w.stderr

        start_worker()
        _wait_nodes(lab, env, 2)
        print(f'ray cluster up in {time.monotonic() - t:.1f} s')
        yield {'lab': lab, 'env': env, 'address': f'{HEAD}:{PORT}', 'base': base}
    finally:
        for k in (1, 0):
            _kill_all(lab, k, signal.SIGTERM)
        time.sleep(1.0)
        for k in (1, 0):
            _kill_all(lab, k, signal.SIGKILL)
        left = lab.cleanup()
        shutil.rmtree(temp, ignore_errors=True)
        assert not left, f'namespaces left behind: {left}'


def _wait_nodes(lab, env, n, timeout=120):
    code = ('import ray, sys, time, logging\n'
            f'ray.init(address="{HEAD}:{PORT}", logging_level=logging.ERROR)\n'
            f't = time.time()\n'
            f'while len([x for x in ray.nodes() if x["Alive"]]) < {n}:\n'
            f'    assert time.time() - t < {timeout}, ray.nodes()\n'
            '    time.sleep(0.5)\n')
    out = subprocess.run([*lab.exec_prefix(0), sys.executable, '-c', code], env=env,
                         capture_output=True, text=True, timeout=timeout + 60)
    assert out.returncode == 0, out.stdout + out.stderr


def _sweep_argv(c, out, algos, steps, *extra):
    return [*c['lab'].exec_prefix(0), sys.executable, '-m', 'ued_ros.cli.sweep', '--scale',
            'smoke', '--algos', algos, '--envs', ENV, '--steps', str(steps), '--out', str(out),
            '--backend', 'ray', '--address', c['address'], '--domain-base', '141',
            '--eval-episodes', '2', '--summary-period', '3', '--run-timeout', '900', *extra]


def _sweep(c, out, algos, steps, *extra, timeout=600):
    return subprocess.run(_sweep_argv(c, out, algos, steps, *extra), env=c['env'],
                          capture_output=True, text=True, timeout=timeout)


def _report(c, out):
    proc = subprocess.run([sys.executable, '-m', 'ued_ros.cli.report', str(out), '--episodes',
                           '2'], env=c['env'], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    manifest = json.loads((out / 'report' / 'manifest.json').read_text())
    with open(out / 'report' / 'scores.csv') as f:
        rows = list(csv.DictReader(f))
    return proc.stdout, manifest, rows


def _steps(run):
    with open(run / 'logs' / 'protagonist' / 'episodes.csv') as f:
        return [int(r['step']) for r in csv.DictReader(f)]


def _wait(pred, timeout, proc, what, lines=None):
    """Poll ``pred`` until it is true; fail when the driver ``proc`` ends first or at the
    timeout (``lines``: the driver's output, when a thread reads it)."""
    t = time.monotonic()
    while time.monotonic() - t < timeout:
        got = pred()
        if got:
            return got
        if proc.poll() is not None:
            time.sleep(1.0)
            out = ''.join(lines) if lines is not None else proc.communicate()[0]
            raise AssertionError(f'sweep ended ({proc.returncode}) before {what}:\n'
                                 + out[-4000:])
        time.sleep(0.5)
    raise AssertionError(f'no {what} within {timeout} s' + (
        ':\n' + ''.join(lines)[-4000:] if lines is not None else ''))


RUN_STEPS = 20_000
# The smoke test's Ctrl-C must land mid-run: on a quiet machine a 10,000-step run trains in ~30 s
# (330 steps/s), and both runs finished before the driver's cancellation reached them (CI).
SMOKE_STEPS = 30_000
"""Steps of each run of the smoke and node-loss sweeps: the Ctrl-C (or the node loss) must land
after a run's first checkpoint (step 400) and before it finishes. At 1000 and 3000 steps an
unloaded machine finished a run (3000 steps in 22 s) before the other node's task had started
(Ray's worker start-up is 12-20 s) or before the kill, and the rerun found the runs done."""


def test_smoke_sweep_over_two_nodes_ctrl_c_resume_and_report(cluster, tmp_path):
    lab, out = cluster['lab'], tmp_path / 'sweep'
    names = [f'{ENV}_dr_s0', f'{ENV}_dr_s1']
    t0 = time.monotonic()
    driver = subprocess.Popen(_sweep_argv(cluster, out, 'dr', SMOKE_STEPS, '--seeds', '0,1'),
                              env=cluster['env'], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    try:
        # One run trains on each node (1 CPU per node, 1 CPU per composed run) ...
        where = _wait(lambda: (_trains(lab, 0), _trains(lab, 1))
                      if _trains(lab, 0) and _trains(lab, 1) else None, 240, driver,
                      'a train process on both nodes')
        ran = {pathlib.Path(next(iter(s))).name: ip for s, ip in zip(where, (HEAD, WORKER))}
        assert sorted(ran) == names, ran
        # ... past its first checkpoint; then Ctrl-C on the driver.
        _wait(lambda: all((out / 'runs' / n / 'checkpoints' / 'policy_protagonist.pt')
                          .is_file() for n in names), 240, driver, 'a checkpoint of both runs')
        driver.send_signal(signal.SIGINT)
        log = driver.communicate(timeout=120)[0]
    finally:
        if driver.poll() is None:
            driver.kill()
    assert driver.returncode == 130, log[-4000:]
    assert 'cancelling 2 Ray task(s)' in log, log[-4000:]
    gone = time.monotonic()
    while (_trains(lab, 0) or _trains(lab, 1)) and time.monotonic() - gone < 30:
        time.sleep(0.5)
    assert not _trains(lab, 0) and not _trains(lab, 1), 'a cancelled run still trains'
    first = json.loads((out / 'sweep.json').read_text())
    assert first['invocations'][-1]['interrupted'] is True
    assert {r['status'] for r in first['runs']} == {'stopped'}
    assert first['backend']['name'] == 'ray' and first['storage'] == 'shared'

    # The rerun resumes both runs from their checkpoints and finishes them.
    proc = _sweep(cluster, out, 'dr', SMOKE_STEPS, '--seeds', '0,1')
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    assert '(0 already finished)' in log and log.count(' done  ') == 2, log
    sweep = json.loads((out / 'sweep.json').read_text())
    assert sweep['storage'] == 'shared' and sweep['backend']['name'] == 'ray'
    placed = sweep['backend']['runs']
    assert sorted(placed) == names
    for n in names:
        assert placed[n]['resumed_from'] >= 400, placed  # the smoke preset saves every 400
        assert placed[n]['trained'] and placed[n]['attempt'] == 1
        steps = _steps(out / 'runs' / n)
        assert steps == sorted(set(steps)) and steps[-1] <= SMOKE_STEPS, steps
        assert json.loads((out / 'runs' / n / 'run.json').read_text())['resumes'] == 1
    assert {r['status'] for r in sweep['runs']} == {'done'}
    # The driver checked every run's records (ued-ros check), as a local sweep does.
    assert all('check: records agree' in r['note'] for r in sweep['runs']), sweep['runs']
    print('two-node smoke: first invocation ran', json.dumps(ran), '; rerun placement',
          json.dumps(placed), f'; {time.monotonic() - t0:.0f} s in all')
    (tmp_path / 'figures.json').write_text(json.dumps({'first': ran, 'rerun': placed}))

    text, manifest, rows = _report(cluster, out)
    assert sorted(r['name'] for r in manifest['runs']) == names
    assert {r['table'] for r in rows} == {'default', 'level1', 'level2', 'level3'}
    assert all(r['algo'] == 'dr' and int(r['n_rollouts']) == 2 * 2 for r in rows), rows
    assert 'transfer evaluation of' not in text  # evaluated on the nodes already

    # Nothing left to do: no task is submitted.
    proc = _sweep(cluster, out, 'dr', SMOKE_STEPS, '--seeds', '0,1', '--no-report')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert '(2 already finished)' in proc.stdout and ' done  ' not in proc.stdout


def test_run_with_bad_parameters_fails_once_with_its_log_tail(cluster, tmp_path):
    out = tmp_path / 'bad'
    proc = _sweep(cluster, out, 'plr_robust', 600, '--set', 'teacher.algo_config.temperature=-1',
                  '--no-report')
    log = proc.stdout + proc.stderr
    assert proc.returncode == 1, log[-4000:]
    assert f'FAILED {ENV}_plr_robust_s0' in log and 'ued-ros train exited 2' in log, log
    assert re.search(r'\| .*temperature', log), log  # the log tail names the bad value
    sweep = json.loads((out / 'sweep.json').read_text())
    run = sweep['backend']['runs'][f'{ENV}_plr_robust_s0']
    assert run['attempts'] == [run['node']] and run['attempt'] == 1, run  # not retried
    assert [r['status'] for r in sweep['runs']] == ['failed']


def test_per_task_overhead_against_a_local_sweep_of_the_same_runs(cluster, tmp_path):
    """Runs before the node-loss test, which kills the worker node of the module's cluster.
    The same two runs through the local pool (2 jobs on this machine's 2 cores) and through
    Ray (one per 1-CPU node, the same 2 cores): both finish with the same runs; the figures
    (wall, train and evaluation seconds, Ray's start latency and task overhead) are printed
    for docs/CLUSTER.md, not asserted (the machine is shared)."""
    names = [f'{ENV}_dr_s0', f'{ENV}_dr_s1']
    local_out, ray_out = tmp_path / 'local', tmp_path / 'ray'
    local = subprocess.run(
        [sys.executable, '-m', 'ued_ros.cli.sweep', '--scale', 'smoke', '--algos', 'dr',
         '--envs', ENV, '--steps', '600', '--seeds', '0,1', '--out', str(local_out), '--jobs',
         '2', '--domain-base', '145', '--eval-episodes', '2', '--no-report'],
        env=cluster['env'], capture_output=True, text=True, timeout=600)
    assert local.returncode == 0, local.stdout + local.stderr
    ray_run = _sweep(cluster, ray_out, 'dr', 600, '--seeds', '0,1', '--no-report')
    assert ray_run.returncode == 0, ray_run.stdout + ray_run.stderr
    ls = json.loads((local_out / 'sweep.json').read_text())
    rs = json.loads((ray_out / 'sweep.json').read_text())
    assert [r['status'] for r in ls['runs']] == ['done', 'done'] == \
        [r['status'] for r in rs['runs']]
    placed = rs['backend']['runs']
    assert sorted(placed) == names and {placed[n]['node'] for n in names} == {HEAD, WORKER}
    for n in names:
        p = placed[n]
        assert p['attempt'] == 1 and p['train_s'] > 0 and p['eval_s'] > 0, p
        assert p['start_latency_s'] >= 0 and p['task_other_s'] >= 0, p
        for out in (local_out, ray_out):
            assert _steps(out / 'runs' / n)[-1] <= 600
    figures = {
        'local': {'wall_s': round(ls['wall_s'], 1),
                  'train_s': {r['name']: round(r['seconds'], 1) for r in ls['runs']}},
        'ray': {'wall_s': round(rs['wall_s'], 1), 'runs': {
            n: {k: (round(v, 2) if isinstance(v, float) else v) for k, v in placed[n].items()
                if k in ('node', 'train_s', 'eval_s', 'start_latency_s', 'task_other_s',
                         'return_s', 'seconds')} for n in names}},
        'load_1min': [ls['invocations'][-1]['load'], rs['invocations'][-1]['load']]}
    print('overhead:', json.dumps(figures))


def test_node_lost_mid_run_is_retried_and_resumed_without_duplicates(cluster, tmp_path):
    lab, out = cluster['lab'], tmp_path / 'lost'
    scratch = tmp_path / 'scratch'
    names = {f'{ENV}_dr_s0', f'{ENV}_plr_robust_s0'}
    driver = subprocess.Popen(
        _sweep_argv(cluster, out, 'dr,plr_robust', RUN_STEPS, '--storage', 'none', '--scratch',
                    str(scratch)), env=cluster['env'], stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(iter(driver.stdout.readline, '')),
                              daemon=True)
    reader.start()
    try:
        run_dir = pathlib.Path(next(iter(_wait(lambda: _trains(lab, 1), 240, driver,
                                               'a run on the worker node', lines))))
        assert not str(run_dir).startswith(str(out))  # --storage none: node-local scratch
        # The driver's progress line says the worker run's first checkpoint reached it.
        # A policy checkpoint (step >= 400; -1 is a teacher checkpoint only).
        # The kill must land mid-training: a checkpoint from the first half of the run (the
        # final one, sent before the evaluation, makes the retry only evaluate: CI once).
        saved = re.compile(re.escape(f'{run_dir.name} @{WORKER} ') + r'\S+ \[checkpoint '
                           r'([1-9]\d{2,}) at the driver\]')

        def mid_run():
            steps = [int(m.group(1)) for m in map(saved.search, lines) if m]
            return steps and steps[-1] <= RUN_STEPS // 2 and str(run_dir) in _trains(lab, 1)

        _wait(mid_run, 300, driver, 'a first-half policy checkpoint of the worker run at the '
              'driver while it trains', lines)
        killed = _kill_all(lab, 1)
        lost_at = time.monotonic()
        driver.wait(timeout=600)
        reader.join(timeout=30)
        log = ''.join(lines)
    finally:
        if driver.poll() is None:
            driver.kill()
    assert killed >= 3  # raylet, workers, the train process
    assert driver.returncode == 0, log[-5000:]
    sweep = json.loads((out / 'sweep.json').read_text())
    assert sweep['storage'] == 'none'
    placed = sweep['backend']['runs']
    lost = placed[run_dir.name]
    other = placed[(names - {run_dir.name}).pop()]
    assert lost['attempts'] == [WORKER, HEAD] and lost['attempt'] == 2, placed
    assert (lost['resumed_from'] or 0) >= 400, (
        [r['note'] for r in sweep['runs'] if r['name'] == run_dir.name], placed, log[-5000:])
    assert other['attempts'] == [HEAD] and other['resumed_from'] is None, placed
    assert log.count(' done  ') == 2 and 'FAILED' not in log, log
    # The driver checked each run's records on the copy it wrote (no bag: the CSV logs).
    assert all('check: records agree' in r['note'] for r in sweep['runs']), sweep['runs']
    # Progress lines: counts, each running run with its node and step; after the loss the
    # lost run's second attempt on the head.
    progress = [ln for ln in log.splitlines() if re.search(r'\] \d/2 done, \d running, \d '
                                                          r'queued, \d failed', ln)]
    assert any(f'{run_dir.name} @{WORKER}' in ln for ln in progress), log
    assert any(f'{run_dir.name} @{HEAD}' in ln and '(attempt 2)' in ln for ln in progress), log
    assert any('ETA ~' in ln for ln in progress), log
    for n in names:
        run = out / 'runs' / n
        steps = _steps(run)
        assert steps == sorted(set(steps)) and steps[-1] <= RUN_STEPS, (n, steps)
        assert json.loads((run / 'status.json').read_text())['exit_code'] == 0
        transfer = json.loads((run / 'transfer.json').read_text())
        assert transfer['checkpoint_steps'] >= RUN_STEPS
        assert str(scratch) not in (run / 'params.yaml').read_text()  # paths rewritten
    assert json.loads((out / 'runs' / run_dir.name / 'run.json').read_text())['resumes'] == 1
    text, manifest, rows = _report(cluster, out)
    assert sorted(r['name'] for r in manifest['runs']) == sorted(names)
    assert len(rows) == 4 * 2 and 'transfer evaluation of' not in text  # each run once
    print('node loss:', json.dumps({'lost_run': run_dir.name, **lost, 'other': other,
                                    'finished_after_loss_s': round(time.monotonic() - lost_at)}))
