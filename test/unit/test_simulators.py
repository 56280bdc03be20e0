"""K simulator processes per student: slot ranges, topics, ``ued-ros train --simulators K``.

The graph itself (a real SIGKILL of one of two simulators) is test/faults/test_simulator_kill.py.
"""

import json

import pytest

from ued_ros.core.errors import ConfigError
from ued_ros.core.simulators import (check_simulators, locate, shared_remaps, simulator_topic,
                                     slot_range)


def test_global_slots_topics_and_remaps():
    assert [list(slot_range(k, 3)) for k in range(3)] == [[0, 1, 2], [3, 4, 5], [6, 7, 8]]
    assert [locate(s, 3, 3) for s in (0, 2, 3, 8)] == [(0, 0), (0, 2), (1, 0), (2, 2)]
    with pytest.raises(ValueError, match=r'slot 9 is not allowed; allowed: 0 to 8'):
        locate(9, 3, 3)
    assert simulator_topic(0, 'action') == 'action'
    assert simulator_topic(2, 'action') == 'sim_2/action'
    assert simulator_topic(1, 'simulator') == 'sim_1/simulator'
    assert shared_remaps('/ued/r/protagonist', 0) == []
    assert shared_remaps('/ued/r/protagonist/', 1) == [
        ('state', '/ued/r/protagonist/state'), ('sim_episode', '/ued/r/protagonist/sim_episode'),
        ('level_request', '/ued/r/protagonist/level_request')]
    for bad in (0, -1, 257, 1.5, True, '2'):
        with pytest.raises(ConfigError, match=rf'--simulators {bad!r} is not allowed; '
                                              'allowed: an integer from 1 to 256'):
            check_simulators(bad)
    assert check_simulators(16) == 16


def _fake_launch(monkeypatch, tmp_path, **spec_kw):
    from ued_ros.cli import train

    started = {}

    class FakeProc:
        def __init__(self, name, argv, env, log):
            self.name, self.argv, self.log = name, argv, log
            self.start()  # (started here or by train._launch: either way once per name)

        def start(self):
            started[self.name] = (self.argv() if callable(self.argv) else list(self.argv),
                                  self.log)

    monkeypatch.setattr(train, '_Proc', FakeProc)
    spec = train.RunSpec(run_dir=str(tmp_path), **spec_kw)
    roles = train._roles_of(spec.algo)
    train._launch(spec, tmp_path, tmp_path / 'params.yaml', roles, {})
    return train, spec, roles, started


def _ros_args(argv):
    """``{'-r': [...], '-p': [...]}`` of a node command line."""
    out = {'-r': [], '-p': []}
    for flag, value in zip(argv, argv[1:]):
        if flag in out:
            out[flag].append(value)
    return out


def test_train_starts_k_simulators_per_role_with_their_own_index(monkeypatch, tmp_path):
    train, spec, roles, started = _fake_launch(monkeypatch, tmp_path, algo='paired',
                                               simulators=3, num_envs=2)
    for role in roles:
        ns = _ros_args(started[f'{role}/policy'][0])['-r'][0].split(':=', 1)[1]
        assert ns.endswith(f'/{role}')
        for k in range(3):
            argv, log = started[f'{role}/simulator_{k}']
            args = _ros_args(argv)
            assert args['-r'][0] == (f'__ns:={ns}' if k == 0 else f'__ns:={ns}/sim_{k}')
            assert f'simulator_index:={k}' in args['-p'] and f'role:={role}' in args['-p']
            remaps = sorted(args['-r'][1:])
            assert remaps == ([] if k == 0 else sorted(
                f'{t}:={ns}/{t}' for t in ('state', 'sim_episode', 'level_request')))
            assert log.name == f'{role}_simulator_{k}.log'
        assert f'{role}/simulator' not in started
    # Parameters: the policy learns from all 6 slots; the curriculum maps them back.
    params = train.build_params(spec, roles)
    assert params['/**/simulator']['num_envs'] == 2
    assert params['/**/policy']['num_envs'] == 6 and params['/**/policy']['simulators'] == 3
    assert params['/**/curriculum']['simulators'] == 3
    assert params['/**/curriculum']['num_envs'] == 2
    topics = params['/**/recorder']['topics']
    assert {'protagonist/sim_stats', 'protagonist/sim_1/sim_stats',
            'antagonist/sim_2/sim_stats'} <= set(topics)


def test_one_simulator_keeps_the_plain_names(monkeypatch, tmp_path):
    _, _, _, started = _fake_launch(monkeypatch, tmp_path)
    argv, log = started['protagonist/simulator']
    args = _ros_args(argv)
    assert args['-r'] == _ros_args(started['protagonist/policy'][0])['-r'][:1]
    assert args['-r'][0].endswith('/protagonist') and 'simulator_index:=0' in args['-p']
    assert log.name == 'protagonist_simulator.log'


def test_a_killed_simulator_restarts_with_its_own_command_line(monkeypatch, tmp_path):
    from ued_ros.cli import train
    from ued_ros.cli.supervise import _restart_dead

    class Dead:
        """A node process that died (SIGKILL) once and is then running again."""

        def __init__(self, name, argv):
            self.name, self.argv, self.restarts, self.exits = name, argv, 0, []
            self.rc, self.starts = -9, []

        def poll(self):
            return self.rc

        def start(self):
            self.starts.append(list(self.argv))
            self.rc = None

        def tail(self):
            return ''

    procs = {f'protagonist/simulator_{k}': Dead(f'protagonist/simulator_{k}', [f'argv {k}'])
             for k in range(2)}
    procs['protagonist/simulator_0'].rc = None  # only simulator 1 died
    out = []
    spec = train.RunSpec(simulators=2)
    assert _restart_dead(procs, 'protagonist/policy', spec, tmp_path,
                         type('O', (), {'write': lambda s, x: out.append(x),
                                        'flush': lambda s: None})()) is None
    assert procs['protagonist/simulator_1'].starts == [['argv 1']]
    assert procs['protagonist/simulator_0'].starts == []
    assert 'protagonist/simulator_1 exited with -9; restarting (1/3): starts new episodes' \
        in ''.join(out)


def test_bad_simulators_and_resume_checks(tmp_path):
    from ued_ros.cli import train

    spec = train.RunSpec(simulators=0, run_dir=str(tmp_path / 'a'))
    with pytest.raises(ConfigError, match=r'--simulators 0 is not allowed; allowed: an integer'):
        train.prepare(spec)
    spec = train.RunSpec(simulators=2, composed=True, run_dir=str(tmp_path / 'b'))
    with pytest.raises(ConfigError, match='--simulators 2 is not allowed with it'):
        train.prepare(spec)
    # --resume takes K from run.json; another K is refused; a run from before K had one.
    run = tmp_path / 'run'
    run.mkdir()
    (run / 'run.json').write_text(json.dumps({'simulators': 2, 'num_envs': 2}))
    spec = train.RunSpec(resume=True)
    train._resume_spec(spec, run)
    assert spec.simulators == 2
    with pytest.raises(ConfigError, match=r'--simulators 4 differs from the run being resumed '
                                          r'\(2 in run.json\); allowed: 2'):
        train._resume_spec(train.RunSpec(resume=True, simulators=4), run)
    (run / 'run.json').write_text(json.dumps({'num_envs': 2}))
    with pytest.raises(ConfigError, match=r'--simulators 2 differs .*\(1 in run.json\)'):
        train._resume_spec(train.RunSpec(resume=True, simulators=2), run)



def test_launch_file_starts_k_simulators_per_role(monkeypatch, tmp_path):
    from test_algo_graph import REPO, _run_launch_file

    from ued_ros.core.algo_graph import launch_nodes

    monkeypatch.chdir(tmp_path)  # the launch's default run_dir: runs/<run_id>
    args, made = _run_launch_file(monkeypatch, algo='paired', run_id='r3', simulators='2',
                                  num_envs='3')
    assert made == launch_nodes('paired', 'Hopper-v5', str(REPO / 'params'), run_id='r3',
                                simulators=2, num_envs=3, run_dir=str(tmp_path / 'runs' / 'r3'))
    sims = [n for n in made if n['executable'] == 'simulator']
    assert [(n['namespace'], n['parameters'][-1]['simulator_index']) for n in sims] == [
        ('/ued/r3/protagonist', 0), ('/ued/r3/protagonist/sim_1', 1),
        ('/ued/r3/antagonist', 0), ('/ued/r3/antagonist/sim_1', 1)]
    assert 'remappings' not in sims[0]
    assert sims[1]['remappings'] == [(t, f'/ued/r3/protagonist/{t}')
                                     for t in ('state', 'sim_episode', 'level_request')]
    assert all(n['parameters'][-1]['num_envs'] == 3 for n in sims)
    by = {n['executable']: n['parameters'][-1] for n in made}
    assert by['policy']['num_envs'] == 6 and by['policy']['simulators'] == 2
    assert by['curriculum']['simulators'] == 2 and by['curriculum']['num_envs'] == 3
    assert 'protagonist/sim_1/sim_stats' in by['recorder']['topics']
    # One simulator, no num_envs: the params files decide, as before.
    plain = launch_nodes('dr', 'Hopper-v5', str(REPO / 'params'), run_id='r3')
    assert 'num_envs' not in plain[0]['parameters'][-1]
    with pytest.raises(ConfigError, match=r'simulators:= 0 is not allowed'):
        launch_nodes('dr', 'Hopper-v5', str(REPO / 'params'), simulators=0)


def test_only_the_first_recorder_of_a_run_catches_up(monkeypatch, tmp_path):
    """A restarted recorder would record the running publishers' kept history a second time."""
    from ued_ros.cli import train

    made = {}

    class FakeProc:
        def __init__(self, name, argv, env, log):
            self.argv = argv
            made[name] = self

        def start(self):
            pass

    monkeypatch.setattr(train, '_Proc', FakeProc)
    spec = train.RunSpec(run_dir=str(tmp_path), algo='dr')
    train._launch(spec, tmp_path, tmp_path / 'params.yaml', train._roles_of(spec.algo), {})
    first = _ros_args(made['recorder'].argv())['-p']
    assert 'catch_up:=true' in first and f'bag_path:={tmp_path / "bag"}' in first
    (tmp_path / 'bag').mkdir()  # what the first recorder wrote
    again = _ros_args(made['recorder'].argv())['-p']  # the supervisor's restart
    assert 'catch_up:=false' in again and f'bag_path:={tmp_path / "bag_1"}' in again
