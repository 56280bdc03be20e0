"""Every node of the training graph starts on the params files launch_ros gives it (issue 25).

``ros2 launch ued_ros train.launch.py`` hands each node the package's params files and, for
every dict of parameters, a temporary file that launch_ros writes with ``yaml.dump``: lists
come out as ``!!python/tuple`` (the curriculum's ``roles``), which the nodes' own params-file
check refused, so under launch the curriculum died at start and the run went on without it.

This test starts the PAIRED graph (two roles, two simulators per role, the recorder: every node
kind, every list-valued parameter) with exactly the command lines launch_ros builds
(``<exe> --ros-args -r __ns:=<ns> --params-file ...``), the temporary files written by
launch_ros itself when it is installed and else as it writes them (ued_test_helpers). Every node
must come up, levels must be assigned to both roles and scored, no node may exit before the
protagonist's policy finishes its ``total_steps``.
"""

import csv
import math
import pathlib
import subprocess
import time

import pytest

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('ued_ros_msgs.msg')

pytestmark = [pytest.mark.graph, pytest.mark.slow]

from ued_test_helpers import BIN, launch_ros_params_args, stop_node  # noqa: E402

PARAMS = pathlib.Path(__file__).resolve().parents[2] / 'params'

TINY = """\
/**/simulator:
  ros__parameters:
    max_episode_steps: 60
/**/policy:
  ros__parameters:
    total_steps: 600
    max_episode_steps: 60
    eval_interval: 100000
    checkpoint_every: 100000
    sac: {learning_starts: 100, update_interval: 50, updates_per_interval: 5, batch_size: 32,
          buffer_size: 5000}
/**/teacher:
  ros__parameters:
    algo_config: {rollout_size: 4}
"""


def test_graph_starts_on_launch_ros_params_files(ros_env, tmp_path):
    from ued_ros.core.algo_graph import launch_nodes
    from ued_ros.core.params_files import load_params_file

    user = tmp_path / 'tiny.yaml'
    user.write_text(TINY)
    run = tmp_path / 'run'
    specs = launch_nodes('paired', 'Hopper-v5', PARAMS, user_files=[str(user)], record=True,
                         run_id='lp1', simulators=2, run_dir=str(run))
    files = tmp_path / 'launch_files'
    files.mkdir()
    procs, names, sources = [], [], set()
    try:
        for k, spec in enumerate(specs):
            args, source = launch_ros_params_args(spec['parameters'], files)
            sources.add(source)
            written = [pathlib.Path(p) for p in args[1::2] if 'launch_params_' in p]
            for path in written:
                load_params_file(path)  # the nodes' own check of their files: no error
            if spec['executable'] == 'curriculum':  # what broke it: a list as a tuple
                assert any('roles: !!python/tuple' in p.read_text() for p in written)
            remaps = [a for src, dst in spec.get('remappings', ()) for a in
                      ('-r', f'{src}:={dst}')]
            argv = [str(BIN / spec['executable']), '--ros-args', '-r',
                    f'__ns:={spec["namespace"]}', *args, *remaps]
            log = open(tmp_path / f'{k}_{spec["executable"]}.log', 'w')
            procs.append(subprocess.Popen(argv, env=ros_env, stdout=log,
                                          stderr=subprocess.STDOUT, start_new_session=True))
            names.append(f'{spec["namespace"]}/{spec["executable"]}')
        assert len(sources) == 1
        main = next(p for p, s in zip(procs, specs) if s['executable'] == 'policy'
                    and 'total_steps' not in s['parameters'][-1])
        deadline = time.monotonic() + 420
        while main.poll() is None and time.monotonic() < deadline:
            dead = [(n, p.returncode) for n, p in zip(names, procs) if p.poll() is not None]
            assert not dead, f'nodes exited before the run ended: {dead}; logs in {tmp_path}'
            time.sleep(1.0)
        assert main.returncode == 0, f'protagonist policy: {main.returncode}; see {tmp_path}'
        others = [(n, p.poll()) for n, p in zip(names, procs) if p is not main]
        assert all(code is None for _, code in others), others
    finally:
        for p in procs:
            stop_node(p)
    with open(run / 'logs' / 'teacher_levels.csv') as f:
        rows = list(csv.DictReader(f))
    assert {r['role'] for r in rows} == {'protagonist', 'antagonist'}
    assert {int(r['slot']) for r in rows} == {0, 1}  # two simulators per role, one slot each
    with open(run / 'logs' / 'teacher_events.csv') as f:
        regrets = [float(r['value']) for r in csv.DictReader(f) if r['kind'] == 'regret']
    assert regrets and all(math.isfinite(v) for v in regrets), 'no level scored (regret)'
    for role in ('protagonist', 'antagonist'):
        with open(run / 'logs' / role / 'episodes.csv') as f:
            assert len(list(csv.DictReader(f))) >= 2, role
    assert (run / 'bag').is_dir()
