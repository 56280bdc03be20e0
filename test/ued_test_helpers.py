"""Helpers shared by tests in several folders (importable: test/conftest.py puts test/ on the
path): a policy checkpoint in the policy node's layout, and node processes started and stopped
the way the tests do it."""

import csv
import pathlib
import subprocess
import sys

import numpy as np

BIN = pathlib.Path(sys.executable).parent
"""The venv's bin/ (console scripts: robot, deploy, ued-ros, ...)."""


def write_policy_checkpoint(path, env_id='Hopper-v5', obs_mode=None, seed=1, obs_dim=None,
                            act_low=None, act_high=None):
    """An untrained policy checkpoint in the layout the policy node writes (normaliser fed).

    ``obs_mode`` None writes no ``obs_mode`` key (a checkpoint from before it existed).
    """
    from ued_ros.core import checkpoint
    from ued_ros.robot.obs_mapping import robot_interface
    from ued_ros.core.sac.agent import SACAgent
    from ued_ros.core.sac.config import SACConfig

    path = pathlib.Path(path)
    if obs_dim is None:
        iface = robot_interface(env_id, obs_mode or 'full')
        obs_dim, act_low, act_high = iface.obs_dim, iface.ctrl_low, iface.ctrl_high
    agent = SACAgent(obs_dim, act_low, act_high,
                     SACConfig(hidden_sizes=(32, 32), buffer_size=64, seed=seed))
    rng = np.random.default_rng(seed)
    agent.obs_norm.update(rng.normal(1.0, 2.0, size=(200, obs_dim)))
    state = {'env': env_id, 'role': 'protagonist', 'steps': 1234, 'updates_run': 0,
             'next_eval': 0, 'last_eval_step': 0, 'logs': {}, 'agent': agent.state_dict()}
    if obs_mode is not None:
        state['obs_mode'] = obs_mode
    checkpoint.save(path, state)
    return path


def start_node(executable, env, log_path, *params, ros_args=()):
    """Start console script ``executable`` with ``-p`` ``params`` in its own process group."""
    argv = [str(BIN / executable), '--ros-args', *ros_args]
    for p in params:
        argv += ['-p', p]
    with open(log_path, 'w') as log:
        proc = subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
    proc.log = pathlib.Path(log_path)
    return proc


def stop_node(proc, timeout=15.0):
    """SIGTERM, wait, SIGKILL if it lingers."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def run_ns(run):
    """ROS namespace of run directory ``run`` (``/ued/<run_id>`` from its run.json)."""
    import json

    from ued_ros.core.algo_graph import run_namespace

    return run_namespace(json.loads((pathlib.Path(run) / 'run.json').read_text())['run_id'])


def spawn_module(module, ns, env, log, *params):
    """Start ``python -m ued_ros.ros.<module>`` in namespace ``ns`` with ``-p`` ``params``.

    Output goes to the open file ``log``; the process stays in the test's process group.
    """
    argv = [sys.executable, '-m', f'ued_ros.ros.{module}', '--ros-args', '-r', f'__ns:={ns}']
    for p in params:
        argv += ['-p', p]
    return subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT)


def write_csv(path, header, rows):
    """Write ``rows`` under ``header`` to ``path`` (parents created), as the run logs are."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
