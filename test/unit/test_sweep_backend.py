"""The sweep-backend boundary's pure pieces: resume argv, ROS-domain locks, run-dir transport,
resource requests, option checks and the one-line error without Ray (no cluster here; the
Ray cluster tests are test/e2e/test_sweep_ray.py)."""

import argparse
import json
import os
import pathlib
import sys

import pytest

from ued_ros.cli import sweep_backend as sb
from ued_ros.core.errors import ConfigError

REPO = pathlib.Path(__file__).resolve().parents[2]


def _args(**kw):
    base = dict(backend='local', address='', storage='shared', max_retries=3, cpus_per_run=0,
                scratch='')
    base.update(kw)
    return argparse.Namespace(**base)


def test_resume_argv_drops_overrides_and_params_files_and_adds_resume():
    argv = ['py', '-m', 'ued_ros.cli.main', 'train', '--env', 'Hopper-v5', '--set',
            'policy.eval_interval=200', '--composed', '--params-file', '/x/a.yaml',
            '--run-dir', '/o/runs/r']
    assert sb.resume_argv(argv) == ['py', '-m', 'ued_ros.cli.main', 'train', '--env',
                                    'Hopper-v5', '--composed', '--run-dir', '/o/runs/r',
                                    '--resume']


def test_localize_argv_points_run_dir_and_params_files_at_the_node(tmp_path):
    argv = ['py', 'train', '--params-file', '/driver/p.yaml', '--run-dir', '/driver/runs/r']
    out = sb._localize_argv(argv, tmp_path / 'runs' / 'r', {'/driver/p.yaml': 'a: 1\n'},
                            tmp_path / 'pf')
    assert out[out.index('--run-dir') + 1] == str(tmp_path / 'runs' / 'r')
    local = pathlib.Path(out[out.index('--params-file') + 1])
    assert local.parent == tmp_path / 'pf' and local.read_text() == 'a: 1\n'


def test_lock_domain_gives_distinct_domains_until_released(tmp_path):
    a, la = sb.lock_domain(141, span=2, lock_dir=str(tmp_path))
    b, lb = sb.lock_domain(141, span=2, lock_dir=str(tmp_path))
    assert {a, b} == {141, 142}
    with pytest.raises(RuntimeError, match='141..142 is held'):
        sb.lock_domain(141, span=2, lock_dir=str(tmp_path))
    la.close()
    c, lc = sb.lock_domain(141, span=2, lock_dir=str(tmp_path))
    assert c == a
    lb.close()
    lc.close()


def test_lock_domain_never_leaves_the_valid_range(tmp_path):
    d, lock = sb.lock_domain(231, span=64, start=5, lock_dir=str(tmp_path))
    lock.close()
    assert d in (231, 232)


def test_pack_and_unpack_move_a_run_dir_and_rewrite_its_paths(tmp_path):
    old = tmp_path / 'node' / 'runs' / 'r'
    (old / 'checkpoints').mkdir(parents=True)
    (old / 'logs').mkdir()
    (old / 'bag').mkdir()
    (old / 'ros_logs').mkdir()
    (old / 'bag' / 'b.mcap').write_bytes(b'x' * 100)
    (old / 'ros_logs' / 'x.log').write_text('ros')
    (old / 'checkpoints' / 'policy_protagonist.pt').write_bytes(b'\x00ckpt')
    (old / 'checkpoints' / '.tmp-1.pt').write_bytes(b'partial')
    os.utime(old / 'checkpoints' / 'policy_protagonist.pt', (1000.0, 1000.0))
    (old / 'logs' / 'episodes.csv').write_text('step,return\n1,2\n')
    (old / 'run.json').write_text(json.dumps({'params': {'log_dir': str(old / 'logs')}}))
    (old / 'params.yaml').write_text(f"log_dir: {old / 'logs'}\n")
    data = sb.pack_run(old)
    new = tmp_path / 'driver' / 'runs' / 'r'
    new.mkdir(parents=True)
    (new / 'stale').write_text('left by an interrupted attempt')
    sb.unpack_run(data, new, str(old.resolve()))
    assert sorted(str(p.relative_to(new)) for p in new.rglob('*') if p.is_file()) == [
        'checkpoints/policy_protagonist.pt', 'logs/episodes.csv', 'params.yaml', 'run.json']
    assert json.loads((new / 'run.json').read_text()) == {
        'params': {'log_dir': str(new.resolve() / 'logs')}}
    assert (new / 'params.yaml').read_text() == f"log_dir: {new.resolve() / 'logs'}\n"
    assert (new / 'checkpoints' / 'policy_protagonist.pt').read_bytes() == b'\x00ckpt'
    assert os.path.getmtime(new / 'checkpoints' / 'policy_protagonist.pt') == 1000.0
    assert not (new.parent / 'r.unpack').exists()


def test_a_snapshot_reports_the_step_of_the_checkpoint_it_holds(tmp_path):
    """The step sent with a snapshot is read from the archive, not from the file on disk,
    which the run may have replaced since it was packed."""
    from ued_ros.core import checkpoint

    run = tmp_path / 'r'
    checkpoint.save(run / 'checkpoints' / 'policy_protagonist.pt', {'steps': 400})
    data = sb.pack_run(run)
    checkpoint.save(run / 'checkpoints' / 'policy_protagonist.pt', {'steps': 12800})
    assert sb.archive_step(data) == 400
    assert sb._checkpoint_step(run) == 12800
    (run / 'checkpoints' / 'policy_protagonist.pt').unlink()
    assert sb.archive_step(sb.pack_run(run)) == -1  # no policy checkpoint yet
    assert sb.archive_step(b'not a tar') == -1


def test_an_unfinished_run_resumes_and_one_of_another_configuration_restarts(tmp_path):
    from types import SimpleNamespace

    from ued_ros.core import checkpoint

    scale = SimpleNamespace(steps=300, num_envs=1, preset='smoke', overrides=())
    argv = ['py', '-m', 'ued_ros.cli.main', 'train', '--steps', '300', '--set', 'a.b=1']
    run = tmp_path / 'Hopper-v5_dr_s0'
    assert sb.resume_or_restart(run, scale, 'Hopper-v5', 'dr', 0, argv) == (argv, None, '')
    (run / 'checkpoints').mkdir(parents=True)
    (run / 'params.yaml').write_text('{}\n')
    (run / 'run.json').write_text(json.dumps({
        'env': 'Hopper-v5', 'algo': 'dr', 'seed': 0, 'steps': 300, 'num_envs': 1,
        'scale': 'smoke', 'overrides': [], 'params_files': []}))
    checkpoint.save(run / 'checkpoints' / 'policy_protagonist.pt', {'steps': 200})
    got, step, note = sb.resume_or_restart(run, scale, 'Hopper-v5', 'dr', 0, argv)
    assert got == ['py', '-m', 'ued_ros.cli.main', 'train', '--steps', '300', '--resume']
    assert (step, note) == (200, 'resumed from step 200') and run.is_dir()
    # Another seed in the directory: deleted, trained from 0, and the note says why.
    got, step, note = sb.resume_or_restart(run, scale, 'Hopper-v5', 'dr', 1, argv)
    assert got == argv and step is None and not run.exists()
    assert note == ("the earlier attempt's run directory was not resumed (seed is 0, "
                    'requested 1): trained from step 0')


def test_algo_config_overrides_reach_only_the_algorithms_that_have_the_field(tmp_path):
    from ued_ros.cli import sweep as S

    overrides = ('teacher.algo_config.capacity=500', 'policy.eval_interval=100')
    assert sb.overrides_for(overrides, 'plr_robust') == list(overrides)
    assert sb.overrides_for(overrides, 'dr') == ['policy.eval_interval=100']
    assert sb.overrides_for(overrides, 'sfl') == ['policy.eval_interval=100']  # no capacity
    scale = S.replace(S.SCALES['smoke'], overrides=overrides)
    argv = S.train_argv(scale, 'Hopper-v5', 'dr', 0, tmp_path / 'r')
    assert 'teacher.algo_config.capacity=500' not in argv and 'policy.eval_interval=100' in argv
    argv = S.train_argv(scale, 'Hopper-v5', 'accel', 0, tmp_path / 'r')
    assert argv[argv.index('teacher.algo_config.capacity=500') - 1] == '--set'
    sb.check_algo_overrides(overrides, ('dr', 'plr_robust'))
    with pytest.raises(ConfigError, match=r"'teacher.algo_config.capacity=500': no algorithm "
                                          r"of this sweep \(dr, sfl\) has algo_config.capacity; "
                                          r"allowed: .*buffer_size"):
        sb.check_algo_overrides(overrides, ('dr', 'sfl'))
    with pytest.raises(ConfigError, match='capacty; allowed: .*capacity'):
        sb.check_algo_overrides(('teacher.algo_config.capacty=5',), ('plr_robust',))


def test_cpus_per_run_counts_the_processes_a_run_starts():
    assert sb.cpus_per_run('dr', composed=True) == 1
    assert sb.cpus_per_run('dr', composed=False) == 2  # a simulator and a policy
    assert sb.cpus_per_run('paired', composed=False) == 4  # two students
    assert sb.cpus_per_run('paired', composed=True) == 1


def test_update_threads_that_outnumber_the_cores_are_warned_about_before_a_sweep(tmp_path):
    import dataclasses

    from ued_ros.cli.sweep import SCALES, update_threads_warning

    study = SCALES['study']  # composed, two runs at a time on 2 cores
    assert update_threads_warning(study, ('dr',), jobs=2, cores=2) is None  # the defaults
    two = dataclasses.replace(study, overrides=study.overrides + (
        'policy.sac.update_threads=2',))
    # 2 runs x 1 student x 2 threads = 4 threads on 2 cores; 1 run fits (2 // 2 = 1).
    text = update_threads_warning(two, ('dr',), jobs=2, cores=2)
    assert text.startswith('warning: 2 parallel run(s) x 1 student(s) x 2 threads per update')
    assert 'sac.update_threads 2' in text and '= 4 threads on 2 cores' in text
    assert '--jobs 1, or one thread per update' in text
    assert update_threads_warning(two, ('dr',), jobs=1, cores=2) is None  # 2 threads, 2 cores
    assert update_threads_warning(two, ('dr',), jobs=2, cores=4) is None
    auto = dataclasses.replace(study, overrides=study.overrides + (
        'policy.sac.update_threads=-1',))
    assert update_threads_warning(auto, ('dr',), jobs=2, cores=2) is None  # auto backs off
    # PAIRED has two students: 1 run x 2 x 2 = 4 on 2 cores, and no --jobs fits.
    text = update_threads_warning(two, ('dr', 'paired'), jobs=1, cores=2)
    assert 'x 2 student(s) x 2 threads' in text and '(paired:' in text
    assert '--jobs' not in text.split('without oversubscription:')[1]
    # critic_threads 2 adds its helper thread to the one torch thread; a params file counts.
    f = tmp_path / 'twins.yaml'
    f.write_text('/**/policy:\n  ros__parameters:\n    sac:\n      critic_threads: 2\n')
    text = update_threads_warning(study, ('dr',), jobs=2, cores=2, params_files=[str(f)])
    assert 'x 2 threads per update' in text and 'sac.critic_threads 2' in text


def test_options_reject_ray_options_with_the_local_backend():
    assert sb.options_from_args(_args()).backend == 'local'
    with pytest.raises(ConfigError, match='--storage none .* allowed with --backend local'):
        sb.options_from_args(_args(storage='none'))
    with pytest.raises(ConfigError, match='--max-retries -1'):
        sb.options_from_args(_args(max_retries=-1))


def test_ray_backend_without_ray_is_one_line_saying_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, 'ray', None)  # import ray -> ImportError
    with pytest.raises(ConfigError) as err:
        sb.options_from_args(_args(backend='ray'))
    assert "pip install -e '.[ray]'" in str(err.value) and '\n' not in str(err.value)


def test_sweep_cli_without_ray_exits_2_with_the_install_line(tmp_path, monkeypatch, capsys):
    from ued_ros.cli.main import main

    monkeypatch.setitem(sys.modules, 'ray', None)  # import ray -> ImportError
    assert main(['sweep', '--backend', 'ray', '--out', str(tmp_path / 's')]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('error: --backend ray needs Ray'), lines
    assert "pip install -e '.[ray]'" in lines[0]
    assert not (tmp_path / 's').exists()  # nothing written


def test_ray_pin_is_the_same_in_setup_py_and_requirements_ray():
    pins = [ln.strip() for ln in (REPO / 'requirements-ray.txt').read_text().splitlines()
            if ln.strip() and not ln.startswith('#')]
    assert pins == [sb.RAY_PIN]
    assert f"extras_require={{'ray': ['{sb.RAY_PIN}']}}" in (REPO / 'setup.py').read_text()


# --- ued-ros check of Ray runs, on the driver's copy of the run directory --------------------


def _node_run(path: pathlib.Path, repeat_episode: bool) -> pathlib.Path:
    """A run directory as a task leaves it: one episode in episodes.csv and the teacher's
    record of it (``repeat_episode``: the episode's key twice, a disagreement)."""
    (path / 'logs' / 'protagonist').mkdir(parents=True)
    episode = '0,1700000000000,0,7,new,1.5,0\n'
    (path / 'logs' / 'protagonist' / 'episodes.csv').write_text(
        'slot,generation,episode_index,level_id,origin,return,fault\n'
        + episode * (2 if repeat_episode else 1))
    (path / 'logs' / 'teacher_levels.csv').write_text(
        'role,slot,generation,episode_index,status,level_id,origin\n'
        'protagonist,0,1700000000000,0,assigned,7,new\n'
        'protagonist,0,1700000000000,0,ran,7,new\n')
    (path / 'logs' / 'teacher_events.csv').write_text('kind,level_id,detail\nnew,7,a\n')
    (path / 'run.json').write_text(json.dumps({'roles': ['protagonist']}))
    return path


class _FakeRay:
    """What RayRunner._collect uses of ray: get() of a finished task's result, exceptions."""

    class exceptions:  # noqa: N801 - the attribute path of ray.exceptions
        class RayError(Exception):
            pass

        class TaskCancelledError(RayError):
            pass

        class RayTaskError(RayError):
            pass

    def __init__(self, result):
        self.result = result

    def get(self, ref):
        return self.result


def _collect(tmp_path, storage, result):
    import io
    import shutil

    from ued_ros.cli.sweep import SCALES, RunPlan

    out = tmp_path / 'out'
    plan = RunPlan('Hopper-v5', 'dr', 0, out / 'runs' / 'Hopper-v5_dr_s0', ['py'],
                   status='queued')
    if storage == 'shared' and 'node_dir' in result:
        shutil.copytree(result.pop('node_dir'), plan.run_dir)
    elif 'node_dir' in result:  # sent back: packed on the node, then the node's copy is gone
        node = result.pop('node_dir')
        result.update(files=sb.pack_run(node), files_path=str(node.resolve()), log=b'train\n')
        shutil.rmtree(node)
    stream = io.StringIO()
    runner = sb.RayRunner(sb.Options(backend='ray', storage=storage), [plan], SCALES['smoke'],
                          out, 141, 0.0, stream)
    base = {'name': plan.name, 'node': '10.0.0.2', 'attempt': 1, 'domain': 141,
            'resumed_from': None, 'trained': True, 'started': 0.0, 'seconds': 3.0,
            'train_s': 2.0, 'eval_s': 0.5}
    runner._collect(_FakeRay({**base, **result}), 'ref', plan)
    return plan, stream.getvalue()


@pytest.mark.parametrize('storage', ['shared', 'none'])
def test_ray_runs_are_checked_on_the_driver_like_local_runs(tmp_path, storage):
    """A trained and evaluated Ray run gets ``ued-ros check``'s line in its note; with
    ``--storage none`` on the copy the driver wrote (the node's copy is gone by then)."""
    evaluated = {'returncode': 0, 'status': 'done', 'note': 'transfer: 3 levels'}
    plan, line = _collect(tmp_path / 'a', storage, {
        **evaluated, 'node_dir': _node_run(tmp_path / 'node_a', repeat_episode=False)})
    assert plan.status == 'done', plan.note
    assert plan.note == 'transfer: 3 levels; check: records agree (1 notes)'  # 'no bag'
    assert 'done' in line and 'check: records agree' in line

    plan, line = _collect(tmp_path / 'b', storage, {
        **evaluated, 'node_dir': _node_run(tmp_path / 'node_b', repeat_episode=True)})
    assert plan.status == 'failed'
    assert plan.note.startswith('transfer: 3 levels; check: 1 disagreement(s): protagonist '
                                'episodes.csv: 1 episode keys (slot, generation, episode_index) '
                                'repeat')
    assert f'(ued-ros check {plan.run_dir})' in plan.note and 'FAILED' in line


def test_ray_runs_not_trained_to_the_end_are_not_checked(tmp_path):
    """A run whose train exited non-zero, or that was stopped, keeps its own note; a failed
    evaluation stays failed whatever the check says."""
    plan, _ = _collect(tmp_path / 'a', 'shared', {
        'returncode': 1, 'status': 'failed', 'note': 'ued-ros train exited 1: bad value'})
    assert (plan.status, plan.note) == ('failed', 'ued-ros train exited 1: bad value')
    plan, _ = _collect(tmp_path / 'b', 'shared', {
        'returncode': -2, 'status': 'stopped', 'note': 'cancelled by the user'})
    assert (plan.status, plan.note) == ('stopped', 'cancelled by the user')
    plan, _ = _collect(tmp_path / 'c', 'shared', {
        'returncode': 0, 'status': 'failed', 'note': 'evaluation failed: x',
        'node_dir': _node_run(tmp_path / 'node_c', repeat_episode=False)})
    assert plan.status == 'failed'
    assert plan.note == 'evaluation failed: x; check: records agree (1 notes)'  # 'no bag'


def test_sweep_env_options_reach_every_run_and_a_changed_model_is_another_run(tmp_path,
                                                                               monkeypatch):
    """``ued-ros sweep --env-option``: checked against the sweep's envs before anything runs,
    passed to every run's ``ued-ros train`` (the model path made absolute), dropped from a
    resume (the run keeps its recorded options and model copy), and part of the configuration
    a finished or interrupted run is compared with: the options by value, the user's model by
    content, the env's own model whatever Gymnasium release ships it."""
    pytest.importorskip('gymnasium')
    pytest.importorskip('mujoco')
    from ued_ros.cli import sweep as S
    from ued_ros.core.env_options import copy_model, model_record, parse_env_options
    from ued_ros.core.errors import UnknownNameError
    from ued_test_helpers import HOPPER2, write_hopper2

    xml = write_hopper2(tmp_path).resolve()
    monkeypatch.chdir(tmp_path)
    parser = argparse.ArgumentParser()
    S.add_parser(parser.add_subparsers())

    def scale_of(*options):
        argv = ['sweep', '--scale', 'smoke', '--envs', 'Hopper-v5']
        for o in options:
            argv += ['--env-option', o]
        return S.resolve_scale(parser.parse_args(argv))

    scale = scale_of('xml_file=robots/hopper2.xml', 'frame_skip=2')
    assert scale.env_options == ('frame_skip=2', f'xml_file={xml}')
    run = tmp_path / 'runs' / 'Hopper-v5_dr_s0'
    argv = S.train_argv(scale, 'Hopper-v5', 'dr', 0, run)
    i = argv.index('--env-option')
    assert argv[i:i + 4] == ['--env-option', 'frame_skip=2', '--env-option', f'xml_file={xml}']
    assert '--env-option' not in sb.resume_argv(argv)
    with pytest.raises(UnknownNameError, match="env option of Hopper-v5.*'gear'"):
        scale_of('gear=2')
    with pytest.raises(ConfigError, match='robots/nope.xml'):
        scale_of('xml_file=robots/nope.xml')

    # run.json as ued-ros train writes it: the options pointing at the run's copy of the model.
    copied = copy_model('Hopper-v5', parse_env_options('Hopper-v5', list(scale.env_options)),
                        run / 'model')
    info = {'env': 'Hopper-v5', 'algo': 'dr', 'seed': 0, 'steps': scale.steps,
            'num_envs': 1, 'scale': 'smoke', 'overrides': list(scale.overrides),
            'params_files': [], 'env_options': ['frame_skip=2',
                                                f'xml_file={run / "model" / "hopper2.xml"}'],
            'model': {**model_record('Hopper-v5', copied), 'source': str(xml)}}
    (run / 'run.json').write_text(json.dumps(info))
    assert sb._mismatch(run, scale, 'Hopper-v5', 'dr', 0, argv) == []
    other = scale_of('xml_file=robots/hopper2.xml', 'frame_skip=3')
    diff = sb._mismatch(run, other, 'Hopper-v5', 'dr', 0,
                        S.train_argv(other, 'Hopper-v5', 'dr', 0, run))
    assert diff == ["env_options is ['frame_skip=2'], requested ['frame_skip=3']"]
    xml.write_text(HOPPER2.replace('gear="150"', 'gear="160"'))  # the user edits the model
    diff = sb._mismatch(run, scale, 'Hopper-v5', 'dr', 0, argv)
    assert len(diff) == 1 and diff[0].startswith('model is hopper2.xml sha256 ')
    assert 'requested hopper2.xml sha256' in diff[0]
    # The env's own model: a finished run of it matches a sweep without options even when
    # its recorded hash is another Gymnasium release's, and differs from an own model.
    plain = scale_of()
    info.update(env_options=[], model={'name': 'hopper.xml', 'tree_sha256': '0' * 64,
                                       'sha256': '0' * 64, 'gymnasium_default': True})
    (run / 'run.json').write_text(json.dumps(info))
    plain_argv = S.train_argv(plain, 'Hopper-v5', 'dr', 0, run)
    assert sb._mismatch(run, plain, 'Hopper-v5', 'dr', 0, plain_argv) == []
    del info['model']  # a run from before models were recorded: the env's own model
    (run / 'run.json').write_text(json.dumps(info))
    assert sb._mismatch(run, plain, 'Hopper-v5', 'dr', 0, plain_argv) == []
    own = scale_of('xml_file=robots/hopper2.xml')
    own_argv = S.train_argv(own, 'Hopper-v5', 'dr', 0, run)
    diff = sb._mismatch(run, own, 'Hopper-v5', 'dr', 0, own_argv)
    assert len(diff) == 1 and diff[0].startswith("model is the env's default, requested "
                                                 'hopper2.xml sha256')


def test_a_sweep_records_its_wall_time_at_every_progress_summary(tmp_path, monkeypatch):
    """sweep.json holds the running invocation after each summary (wall time and load so far,
    ``interrupted`` None), so a sweep killed from outside keeps them; its end replaces that
    record with the final one."""
    from ued_ros.analysis.study import read_sweep_invocations
    from ued_ros.cli import sweep as S

    seen = []

    class Runner:  # the runner boundary: what a backend does with the plans is not tested here
        def __init__(self, *a):
            import time

            self.started, self.load_samples = time.time() - 5.0, [[1.0, 1.0, 1.0]]
            self.on_summary = None

        def execute(self, period):
            self.load_samples.append([3.0, 2.0, 2.0])
            self.on_summary()
            seen.append(read_sweep_invocations(out / 'sweep.json'))

        def describe(self):
            return {'name': 'local'}

        def summary(self):
            return 'summary'

    out = tmp_path / 'sw'
    (out).mkdir()
    (out / 'sweep.json').write_text(json.dumps({'started': 'EARLIER', 'invocations': [
        {'started': 'EARLIER', 'wall_s': 100.0, 'interrupted': False}]}))
    monkeypatch.setattr(sb, 'make_runner', Runner)
    parser = argparse.ArgumentParser()
    S.add_parser(parser.add_subparsers())
    args = parser.parse_args(['sweep', '--scale', 'smoke', '--algos', 'dr', '--envs',
                              'Hopper-v5', '--out', str(out), '--no-report'])
    assert S.run(args, out=open(os.devnull, 'w')) == 0
    (earlier, running), = seen
    assert earlier['wall_s'] == 100.0
    assert running['interrupted'] is None and running['wall_s'] >= 5.0
    assert running['load']['samples'] == 2 and running['load']['max'] == 3.0
    assert 'last progress summary' in running['note']
    final = read_sweep_invocations(out / 'sweep.json')
    assert [i['started'] for i in final] == ['EARLIER', running['started']]
    assert final[1]['interrupted'] is False and 'note' not in final[1]
    assert not (out / 'sweep.json.tmp').exists()


def test_an_own_model_with_ray_storage_none_is_refused_before_any_run(tmp_path, monkeypatch):
    """The model file is not sent to Ray nodes with --storage none: one error naming the
    option and what is allowed, before a cluster is contacted or anything is written."""
    pytest.importorskip('ray')
    pytest.importorskip('mujoco')
    from ued_ros.cli import sweep as S
    from ued_test_helpers import write_hopper2

    xml = write_hopper2(tmp_path)
    parser = argparse.ArgumentParser()
    S.add_parser(parser.add_subparsers())
    out = tmp_path / 'sw'
    args = parser.parse_args(['sweep', '--scale', 'smoke', '--algos', 'dr', '--envs',
                              'Hopper-v5', '--out', str(out), '--backend', 'ray', '--storage',
                              'none', '--env-option', f'xml_file={xml}'])
    monkeypatch.setattr(sb, 'make_runner', lambda *a: pytest.fail('a runner was made'))
    with pytest.raises(ConfigError, match=f"--env-option 'xml_file={xml}' with --storage none"
                                          '.*allowed: --storage shared'):
        S.run(args, out=open(os.devnull, 'w'))
    assert not out.exists()
