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
                            act_low=None, act_high=None, env_options=None):
    """An untrained policy checkpoint in the layout the policy node writes (normaliser fed).

    ``obs_mode`` None writes no ``obs_mode`` key (a checkpoint from before it existed);
    ``env_options`` None writes neither ``env_options`` nor ``model`` (a checkpoint from
    before models were recorded), texts (``xml_file=...``) write both, as the policy node.
    """
    from ued_ros.core.env_options import model_record, option_strings, parse_env_options

    from ued_ros.core import checkpoint
    from ued_ros.robot.obs_mapping import robot_interface
    from ued_ros.core.sac.agent import SACAgent
    from ued_ros.core.sac.config import SACConfig

    path = pathlib.Path(path)
    options = parse_env_options(env_id, env_options)
    if obs_dim is None:
        iface = robot_interface(env_id, obs_mode or 'full', options)
        obs_dim, act_low, act_high = iface.obs_dim, iface.ctrl_low, iface.ctrl_high
    agent = SACAgent(obs_dim, act_low, act_high,
                     SACConfig(hidden_sizes=(32, 32), buffer_size=64, seed=seed))
    rng = np.random.default_rng(seed)
    agent.obs_norm.update(rng.normal(1.0, 2.0, size=(200, obs_dim)))
    state = {'env': env_id, 'role': 'protagonist', 'steps': 1234, 'updates_run': 0,
             'next_eval': 0, 'last_eval_step': 0, 'logs': {}, 'agent': agent.state_dict()}
    if obs_mode is not None:
        state['obs_mode'] = obs_mode
    if env_options is not None:
        state.update(env_options=option_strings(options), model=model_record(env_id, options))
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


def launch_ros_params_args(parameters, tmp_dir):
    """The ``--params-file`` arguments launch_ros (jazzy) gives a Node with ``parameters``.

    Paths pass through; each dict becomes a temporary file, written by launch_ros's own
    functions when it is installed (``normalize_parameters``, ``evaluate_parameters``, then
    ``Node._create_params_file_from_dict``'s ``yaml.dump``), else by :func:`launch_ros_dump`,
    which does what those functions do. Returns (argv, source) with source 'launch_ros' or
    'emulated'.
    """
    import itertools
    import os

    import yaml

    try:
        from launch import LaunchContext
        from launch_ros.utilities import evaluate_parameters, normalize_parameters
    except ImportError:
        evaluated = [launch_ros_evaluate(p) if isinstance(p, dict) else pathlib.Path(p)
                     for p in parameters]
        source = 'emulated'
    else:
        evaluated = evaluate_parameters(LaunchContext(), normalize_parameters(parameters))
        source = 'launch_ros'
    argv, count = [], itertools.count()
    for p in evaluated:
        if isinstance(p, dict):  # launch_ros/actions/node.py _create_params_file_from_dict
            path = os.path.join(tmp_dir, f'launch_params_{next(count)}_{os.getpid()}')
            while os.path.exists(path):
                path = os.path.join(tmp_dir, f'launch_params_{next(count)}_{os.getpid()}')
            with open(path, 'w') as h:
                yaml.dump({'/**': {'ros__parameters': p}}, h, default_flow_style=False)
            p = path
        argv += ['--params-file', str(p)]
    return argv, source


def launch_ros_evaluate(tree, prefix=''):
    """A parameters dict as launch_ros (jazzy) evaluates it, without launch_ros.

    utilities/normalize_parameters.py (``normalize_parameter_dict``: nested dicts flattened
    with '.', a str through ``yaml.dump``, a list of all-int / all-float / all-bool kept as
    a tuple of that type, any other list element-wise through ``yaml.dump``), then
    utilities/evaluate_parameters.py (``evaluate_parameter_dict``: those strings back through
    ``yaml.safe_load``, every list a tuple).
    """
    import yaml

    out = {}
    for key, value in tree.items():
        name = f'{prefix}.{key}' if prefix else key
        if isinstance(value, dict):
            out.update(launch_ros_evaluate(value, name))
        elif isinstance(value, str):
            out[name] = yaml.safe_load(yaml.dump(value))
        elif isinstance(value, (list, tuple)):
            kinds = {type(v) for v in value}
            if kinds == {int}:
                out[name] = tuple(int(v) for v in value)
            elif kinds in ({float}, {int, float}):
                out[name] = tuple(float(v) for v in value)
            elif kinds == {bool}:
                out[name] = tuple(value)
            else:
                out[name] = tuple(yaml.safe_load(yaml.dump(v)) for v in value)
        else:
            out[name] = value
    return out


# A two-actuator hopper (Gymnasium's Hopper-v5 code runs it: rootx/rootz/rooty then the legs),
# with its own gravity, gears, masses, damping and joint ranges, and one included file.
HOPPER2 = """<mujoco model="hopper2">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option gravity="0 0 -9.0" timestep="0.004"/>
  <include file="parts/floor.xml"/>
  <worldbody>
    <body name="torso" pos="0 0 1.25">
      <joint name="rootx" type="slide" axis="1 0 0" limited="false"/>
      <joint name="rootz" type="slide" axis="0 0 1" limited="false" ref="1.25"/>
      <joint name="rooty" type="hinge" axis="0 1 0" limited="false"/>
      <inertial pos="0 0 0" mass="3" diaginertia="0.1 0.1 0.1"/>
      <geom type="capsule" fromto="0 0 0.2 0 0 -0.2" size="0.05" friction="0.8 0.1 0.1"/>
      <body name="thigh" pos="0 0 -0.2">
        <joint name="thigh" type="hinge" axis="0 -1 0" range="-2.0 0.0" limited="true"
               damping="2"/>
        <inertial pos="0 0 -0.2" mass="2" diaginertia="0.05 0.05 0.05"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.45" size="0.04" friction="0.8 0.1 0.1"/>
        <body name="foot" pos="0 0 -0.45">
          <joint name="foot" type="hinge" axis="0 -1 0" range="-0.5 0.5" limited="true"
                 damping="1"/>
          <inertial pos="0.1 0 0" mass="1" diaginertia="0.02 0.02 0.02"/>
          <geom type="capsule" fromto="-0.1 0 0 0.3 0 0" size="0.05" friction="0.8 0.1 0.1"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="thigh" gear="150" ctrlrange="-1 1" ctrllimited="true"/>
    <motor joint="foot" gear="50" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
"""
FLOOR = """<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="20 20 0.1" friction="0.9 0.1 0.1"/>
  </worldbody>
</mujoco>
"""


def write_hopper2(directory):
    """Write :data:`HOPPER2` as ``<directory>/robots/hopper2.xml`` with its include
    ``robots/parts/floor.xml``; return the XML's path."""
    root = pathlib.Path(directory) / 'robots'
    (root / 'parts').mkdir(parents=True, exist_ok=True)
    (root / 'hopper2.xml').write_text(HOPPER2)
    (root / 'parts' / 'floor.xml').write_text(FLOOR)
    return root / 'hopper2.xml'
