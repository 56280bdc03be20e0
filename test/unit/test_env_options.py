"""The user's own robot model (env options): parsing and refusals, everything derived from the
loaded model (level schema, robot interface, limits, stand-in, health rule), the model record
and its copy, and a model that ships inside another pip package (dm_control's cheetah).

Expected values are computed by hand from the XML written by the test
(``ued_test_helpers.HOPPER2``) or from dm_control's XML (quoted where used), never from this
code's output.
"""

import hashlib
import importlib.util
import math
import pathlib

import numpy as np
import pytest

pytest.importorskip('gymnasium')
pytest.importorskip('mujoco')

from ued_ros.core.env_options import (check_same_model, checkpoint_model, copy_model,  # noqa: E402
                                      model_files, model_record, option_strings,
                                      parse_env_options)
from ued_ros.core.errors import ConfigError, UnknownNameError  # noqa: E402
from ued_test_helpers import FLOOR, HOPPER2, write_hopper2  # noqa: E402

@pytest.fixture
def hopper2(tmp_path):
    """The two-actuator hopper (ued_test_helpers.HOPPER2) as robots/hopper2.xml +
    robots/parts/floor.xml."""
    return write_hopper2(tmp_path)


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


# -- parsing and refusals ------------------------------------------------------------------

def test_options_are_typed_as_the_constructor_defaults(hopper2, monkeypatch):
    monkeypatch.chdir(hopper2.parent.parent)  # relative paths resolve against the cwd
    opts = parse_env_options('Ant-v5', ['xml_file=robots/hopper2.xml',
                                        'healthy_z_range=0.2,1.0', 'ctrl_cost_weight=0.25',
                                        'frame_skip=4', 'terminate_when_unhealthy=false',
                                        'forward_reward_weight=2'])
    assert dict(opts) == {'xml_file': str(hopper2.resolve()), 'healthy_z_range': (0.2, 1.0),
                          'ctrl_cost_weight': 0.25, 'frame_skip': 4,
                          'terminate_when_unhealthy': False,
                          # annotated float with the int default 1: a float
                          'forward_reward_weight': 2.0}
    assert isinstance(dict(opts)['frame_skip'], int)
    assert [k for k, _ in opts] == sorted(k for k, _ in opts)
    # The texts read back to the same value (what params.yaml and checkpoints store).
    assert parse_env_options('Ant-v5', option_strings(opts)) == opts
    assert parse_env_options('Ant-v5', {'frame_skip': 4}) == (('frame_skip', 4),)
    # Ant-v5's main_body is annotated int | str: a body id or a body name.
    assert parse_env_options('Ant-v5', ['main_body=torso', 'frame_skip=0x3']) == (
        ('frame_skip', 3), ('main_body', 'torso'))
    assert parse_env_options('Ant-v5', ['main_body=2']) == (('main_body', 2),)
    assert parse_env_options('Ant-v5', []) == () and parse_env_options('Ant-v5', None) == ()


@pytest.mark.parametrize('items, message', [
    (['healthy_z_range=1'], "healthy_z_range='1' of Ant-v5: allowed: 2 comma-separated numbers"),
    (['frame_skip=2.5'], "frame_skip='2.5' of Ant-v5: allowed: an integer (default 5)"),
    (['ctrl_cost_weight=abc'], 'allowed: a number (default 0.5)'),
    (['terminate_when_unhealthy=maybe'], 'allowed: true or false'),
    (['xml_file=does/not/exist.xml'], 'no such file'),
    (['frame_skip=4', 'frame_skip=5'], 'given twice'),
    (['frame_skip'], 'allowed: NAME=VALUE'),
    (['include_cfrc_ext_in_observation=false'], 'is set by obs_mode'),
])
def test_bad_options_are_refused_naming_value_and_allowed(items, message):
    with pytest.raises(ConfigError, match='.*') as info:
        parse_env_options('Ant-v5', items)
    assert message in str(info.value)


def test_unknown_option_lists_the_constructor_keywords():
    with pytest.raises(UnknownNameError) as info:
        parse_env_options('Hopper-v5', ['healthy_z=1'])
    text = str(info.value)
    assert "'healthy_z'" in text
    # Hopper-v5's keywords (inspect.signature of HopperEnv.__init__), rendering ones left out.
    for name in ('xml_file', 'frame_skip', 'healthy_z_range', 'healthy_angle_range',
                 'ctrl_cost_weight', 'reset_noise_scale', 'terminate_when_unhealthy'):
        assert name in text
    assert 'default_camera_config' not in text
    with pytest.raises(UnknownNameError):
        parse_env_options('Hopper-v5', ['render_mode=human'])


# -- everything derives from the loaded model ----------------------------------------------

def test_level_schema_derives_from_the_own_model(hopper2):
    from ued_ros.core.levels import level_space

    opts = parse_env_options('Hopper-v5', [f'xml_file={hopper2}'])
    space = level_space('Hopper-v5', env_options=opts)
    assert space.env_options == opts
    assert space.varied == ('gravity', 'gear_scale')
    g = space.spec('gravity')  # |(0, 0, -9.0)| = 9.0; +-30 %, 0.5x-1.5x
    assert (g.default, g.train_low, g.train_high, g.allowed_low, g.allowed_high) == \
        pytest.approx((9.0, 6.3, 11.7, 4.5, 13.5))
    # Contacts (floor and capsules, contype 1) and damped joints: friction and damping exist.
    assert {'friction_scale', 'mass_scale', 'damping_scale'} <= set(space.names)
    assert level_space('Hopper-v5').spec('gravity').default == pytest.approx(9.81)


def test_level_env_scales_from_the_own_model(hopper2):
    from ued_ros.core.envs import LevelEnv
    from ued_ros.core.levels import level_space

    opts = parse_env_options('Hopper-v5', [f'xml_file={hopper2}'])
    env = LevelEnv('Hopper-v5', level_space('Hopper-v5', env_options=opts))
    try:
        m = env.model
        assert m.body_mass.tolist() == pytest.approx([0.0, 3.0, 2.0, 1.0])
        assert m.actuator_gear[:, 0].tolist() == [150.0, 50.0]
        env.reset(env.space.make({'mass_scale': 1.2, 'gear_scale': 0.5, 'gravity': 10.8,
                                  'damping_scale': 1.5}), seed=0)
        assert m.body_mass.tolist() == pytest.approx([0.0, 3.6, 2.4, 1.2])
        assert m.actuator_gear[:, 0].tolist() == pytest.approx([75.0, 25.0])
        assert m.opt.gravity.tolist() == pytest.approx([0.0, 0.0, -10.8])
        # dofs rootx rootz rooty (undamped) thigh (2) foot (1)
        assert m.dof_damping.tolist() == pytest.approx([0, 0, 0, 3.0, 1.5])
        assert env.observation_space.shape == (9,)  # qpos[1:] (4) + qvel (5)
        assert env.action_space.shape == (2,)
    finally:
        env.close()


def test_robot_interface_and_limits_derive_from_the_own_model(hopper2):
    from ued_ros.robot.obs_mapping import robot_interface

    opts = parse_env_options('Hopper-v5', [f'xml_file={hopper2}'])
    iface = robot_interface('Hopper-v5', 'full', opts)
    assert iface.joints == ('rootx', 'rootz', 'rooty', 'thigh', 'foot')
    assert iface.actuated == ('thigh', 'foot')
    assert iface.joint_qpos.tolist() == [0, 1, 2, 3, 4]
    assert iface.obs_dim == 9 and iface.nq == 5 and iface.nv == 5
    assert iface.effort_high.tolist() == [150.0, 50.0]  # ctrlrange 1 x gear
    assert iface.effort_low.tolist() == [-150.0, -50.0]
    assert iface.actuated_low.tolist() == [-2.0, -0.5]  # jnt_range (radian)
    assert iface.actuated_high.tolist() == [0.0, 0.5]
    assert iface.dt == pytest.approx(4 * 0.004)  # Hopper's frame_skip 4 x timestep
    # frame_skip is an env option too: the control period follows.
    faster = robot_interface('Hopper-v5', 'full', opts + (('frame_skip', 2),))
    assert faster.dt == pytest.approx(2 * 0.004)
    # The world x kept in the observation (exclude_current_positions_from_observation=false).
    with_x = robot_interface('Hopper-v5', 'full', tuple(sorted(
        opts + (('exclude_current_positions_from_observation', False),))))
    assert with_x.obs_dim == 10
    assert with_x.observation(np.arange(5.0), np.zeros(5))[:5].tolist() == [0, 1, 2, 3, 4]


def test_robot_stand_in_and_health_rule_use_the_own_model(hopper2):
    from ued_ros.core.levels import level_space
    from ued_ros.robot.robot_sim import RealTimeRobot
    from ued_ros.robot.safety import EnvHealthRule

    opts = parse_env_options('Hopper-v5', [f'xml_file={hopper2}', 'healthy_z_range=0.5,5.0'])
    robot = RealTimeRobot('Hopper-v5', space=level_space('Hopper-v5', env_options=opts))
    assert robot.joints == ('thigh', 'foot') and robot.num_commands == 2
    assert robot.env.model.actuator_gear[:, 0].tolist() == [150.0, 50.0]
    robot.env.close()
    rule = EnvHealthRule('Hopper-v5', 'full', opts)
    try:
        assert tuple(rule.options['healthy_z_range']) == (0.5, 5.0)
        qpos = np.array([0.0, 0.6, 0.0, -0.5, 0.0])  # z 0.6 inside (0.5, 5.0)
        assert rule(qpos, np.zeros(5))
        qpos[1] = 0.45  # below the option's 0.5 (Gymnasium's default 0.7 would say so too)
        assert not rule(qpos, np.zeros(5))
        qpos[1] = 0.6
        qpos[2] = 0.3  # torso angle outside the default healthy_angle_range (-0.2, 0.2)
        assert not rule(qpos, np.zeros(5))
    finally:
        rule.close()


# -- the record, the copy and the refusals -------------------------------------------------

def test_model_record_hashes_the_xml_and_its_includes(hopper2, tmp_path):
    opts = parse_env_options('Hopper-v5', [f'xml_file={hopper2}'])
    assert model_files(hopper2) == [hopper2.resolve(),
                                    (hopper2.parent / 'parts' / 'floor.xml').resolve()]
    record = model_record('Hopper-v5', opts)
    assert record['name'] == 'hopper2.xml' and record['sha256'] == _sha(HOPPER2)
    assert record['files'] == [{'path': 'hopper2.xml', 'sha256': _sha(HOPPER2)},
                               {'path': 'parts/floor.xml', 'sha256': _sha(FLOOR)}]
    lines = f'hopper2.xml {_sha(HOPPER2)}\nparts/floor.xml {_sha(FLOOR)}\n'
    assert record['tree_sha256'] == _sha(lines)
    assert record['gymnasium_default'] is False
    assert model_record('Hopper-v5')['gymnasium_default'] is True
    assert model_record('Hopper-v5')['name'] == 'hopper.xml'
    # The copy keeps the layout, loads, and is the same model (content, not path).
    copied = copy_model('Hopper-v5', opts, tmp_path / 'run' / 'model')
    xml = dict(copied)['xml_file']
    assert xml == str((tmp_path / 'run' / 'model' / 'hopper2.xml').resolve())
    assert (tmp_path / 'run' / 'model' / 'parts' / 'floor.xml').read_text() == FLOOR
    here = model_record('Hopper-v5', copied)
    check_same_model(record, here, 'trained on', 'now')
    assert copy_model('Hopper-v5', (), tmp_path / 'none') == ()
    assert not (tmp_path / 'none').exists()


def test_a_changed_include_or_another_model_is_refused_by_name(hopper2):
    opts = parse_env_options('Hopper-v5', [f'xml_file={hopper2}'])
    record = model_record('Hopper-v5', opts)
    (hopper2.parent / 'parts' / 'floor.xml').write_text(FLOOR.replace('0.9 0.1', '0.3 0.1'))
    with pytest.raises(ConfigError) as info:
        check_same_model(record, model_record('Hopper-v5', opts), 'checkpoint trained on',
                         'this robot node was started with')
    text = str(info.value)
    assert f'checkpoint trained on model hopper2.xml sha256 {_sha(HOPPER2)[:12]}' in text
    assert 'this robot node was started with hopper2.xml' in text
    with pytest.raises(ConfigError) as info:
        check_same_model(record, model_record('Hopper-v5'), 'checkpoint trained on',
                         'this robot node was started with')
    default = model_record('Hopper-v5')
    assert f'this robot node was started with hopper.xml sha256 {default["sha256"][:12]}' in \
        str(info.value)
    # A checkpoint from before models were recorded: only Gymnasium's default model fits.
    check_same_model(None, default, 'old checkpoint', 'here')
    with pytest.raises(ConfigError, match='records no model'):
        check_same_model(None, record, 'old checkpoint', 'here')


def test_checkpoint_model_uses_the_recorded_options_and_refuses_others(hopper2):
    opts = parse_env_options('Hopper-v5', [f'xml_file={hopper2}', 'healthy_z_range=0.5,5.0'])
    state = {'env': 'Hopper-v5', 'env_options': option_strings(opts),
             'model': model_record('Hopper-v5', opts)}
    got, record = checkpoint_model(state, 'ck.pt', 'Hopper-v5')
    assert got == opts and record['name'] == 'hopper2.xml'
    # The same model and options given again: accepted.
    assert checkpoint_model(state, 'ck.pt', 'Hopper-v5', option_strings(opts))[0] == opts
    with pytest.raises(ConfigError, match=r"trained with env options \{'healthy_z_range'"):
        checkpoint_model(state, 'ck.pt', 'Hopper-v5',
                         [f'xml_file={hopper2}', 'healthy_z_range=0.7,5.0'])
    with pytest.raises(ConfigError, match='trained on model hopper2.xml .*; this node was '
                                          'started with hopper.xml'):
        checkpoint_model(state, 'ck.pt', 'Hopper-v5', ['healthy_z_range=0.5,5.0'])
    # An old checkpoint (no env_options, no model): Gymnasium's default model, unchanged.
    assert checkpoint_model({'env': 'Hopper-v5'}, 'old.pt', 'Hopper-v5')[0] == ()


def test_a_model_the_env_code_cannot_run_names_the_file(tmp_path):
    from ued_ros.core.envs import make_gym_env

    bad = tmp_path / 'broken.xml'
    bad.write_text('<mujoco><worldbody><body><joint type="hinge"/></body></worldbody>'
                   '<actuator><motor joint="nope"/></actuator></mujoco>')
    opts = parse_env_options('Hopper-v5', [f'xml_file={bad}'])
    with pytest.raises(ConfigError, match=r"Hopper-v5 with env options .*broken\.xml.* does "
                                          'not load'):
        make_gym_env('Hopper-v5', env_options=opts)


def test_checkpoint_of_another_actuator_count_is_refused_naming_both(hopper2, tmp_path):
    """A Hopper-v5 policy (3 actions) on the 2-actuator model: the deploy policy names the
    model and both counts."""
    from ued_ros.core import checkpoint
    from ued_ros.core.sac import SACAgent, SACConfig
    from ued_ros.robot.deploy import DeployError, load_deploy_policy
    from ued_ros.robot.obs_mapping import robot_interface

    iface = robot_interface('Hopper-v5')
    agent = SACAgent(iface.obs_dim, iface.ctrl_low.astype(np.float32),
                     iface.ctrl_high.astype(np.float32),
                     SACConfig(hidden_sizes=(8, 8), buffer_size=4, batch_size=2))
    opts = parse_env_options('Hopper-v5', [f'xml_file={hopper2}'])
    path = tmp_path / 'policy_protagonist.pt'
    checkpoint.save(path, {'env': 'Hopper-v5', 'obs_mode': 'full', 'role': 'protagonist',
                           'steps': 0, 'env_options': option_strings(opts),
                           'model': model_record('Hopper-v5', opts),
                           'agent': agent.state_dict(include_replay=False)})
    with pytest.raises(DeployError) as info:
        load_deploy_policy(path)
    text = str(info.value)
    assert 'act_dim 3' in text and 'hopper2.xml' in text and '(2 actuators)' in text
    assert 'allowed: obs_dim 9, act_dim 2' in text


# -- a model shipped by another package: dm_control's cheetah --------------------------------

@pytest.fixture
def dm_cheetah():
    spec = importlib.util.find_spec('dm_control')  # finds, never imports (no dependencies)
    if spec is None:
        pytest.skip("could not import 'dm_control' (requirements-models.txt; scripts/setup.sh "
                    'installs it with --no-deps)')
    path = pathlib.Path(spec.origin).parent / 'suite' / 'cheetah.xml'
    assert path.is_file(), path
    return path


def test_dm_control_cheetah_differs_from_gymnasium_and_what_derives_follows(dm_cheetah):
    from ued_ros.core.envs import make_gym_env
    from ued_ros.core.levels import level_space
    from ued_ros.robot.obs_mapping import robot_interface

    opts = parse_env_options('HalfCheetah-v5', [f'xml_file={dm_cheetah}'])
    record = model_record('HalfCheetah-v5', opts)
    # cheetah.xml includes ./common/skybox.xml, visual.xml and materials.xml.
    assert [f['path'] for f in record['files']] == [
        'cheetah.xml', 'common/skybox.xml', 'common/visual.xml', 'common/materials.xml']
    assert record['sha256'] == hashlib.sha256(dm_cheetah.read_bytes()).hexdigest()
    ours, gym_default = (robot_interface('HalfCheetah-v5', 'full', o) for o in (opts, ()))
    # The same joint layout (Gymnasium's HalfCheetah observation code runs it) ...
    assert ours.joints == gym_default.joints == (
        'rootx', 'rootz', 'rooty', 'bthigh', 'bshin', 'bfoot', 'fthigh', 'fshin', 'ffoot')
    assert ours.obs_dim == gym_default.obs_dim == 17
    # ... but another robot. dm_control's <motor name="fthigh" joint="fthigh" gear="90"/>
    # (Gymnasium: 120); <joint name="bfoot" range="-230 50"/> in degrees (Gymnasium: -.4 .785
    # rad); <joint name="bshin" range="-50 50"/> degrees.
    assert ours.gear.tolist() == [120.0, 90.0, 60.0, 90.0, 60.0, 30.0]
    assert gym_default.gear.tolist() == [120.0, 90.0, 60.0, 120.0, 60.0, 30.0]
    assert ours.effort_high[3] == 90.0 and gym_default.effort_high[3] == 120.0
    assert ours.actuated_low[2] == pytest.approx(math.radians(-230))
    assert ours.actuated_high[1] == pytest.approx(math.radians(50))
    assert gym_default.actuated_low[2] == pytest.approx(-0.4)
    # Values read from the loaded file (bthigh stiffness="240", <option timestep="0.01"/>)
    # and the level schema of the model.
    env = make_gym_env('HalfCheetah-v5', env_options=opts)
    try:
        assert env.unwrapped.model.jnt_stiffness[3] == 240.0
        assert env.unwrapped.model.opt.timestep == 0.01  # <option timestep="0.01"/>
    finally:
        env.close()
    space = level_space('HalfCheetah-v5', env_options=opts)
    assert space.spec('gravity').default == pytest.approx(9.81)
    assert {'friction_scale', 'damping_scale'} <= set(space.names)
    assert record['tree_sha256'] != model_record('HalfCheetah-v5')['tree_sha256']


# -- the train CLI's plumbing: --env-option, params files, --set ---------------------------

def test_train_flag_and_params_file_give_every_env_node_the_same_options(hopper2, tmp_path,
                                                                           monkeypatch):
    from ued_ros.cli.train import RunSpec, build_params, node_key
    from ued_ros.core.params_files import dump_params, load_params_file

    monkeypatch.chdir(hopper2.parent.parent)
    spec = RunSpec(env='Hopper-v5', scale='smoke', run_dir=str(tmp_path / 'a'),
                   env_options=['xml_file=robots/hopper2.xml', 'healthy_z_range=0.5,5'])
    params = build_params(spec, ('protagonist',))
    want = ['healthy_z_range=0.5,5.0', f'xml_file={hopper2.resolve()}']
    for node in ('simulator', 'policy', 'teacher'):
        assert params[node_key(node)]['env_options'] == want
    for node in ('curriculum', 'recorder'):
        assert 'env_options' not in params[node_key(node)]
    assert spec.env_options == want
    # The gravity level parameters of the simulator are doubles of the loaded model's schema.
    dump_params(params, tmp_path / 'p.yaml')
    assert load_params_file(tmp_path / 'p.yaml')[node_key('policy')]['env_options'] == want
    # The same through a params file (relative path: the current directory) ...
    user = tmp_path / 'mine.yaml'
    user.write_text("/**/simulator:\n  ros__parameters:\n    env_options: "
                    "['xml_file=robots/hopper2.xml']\n")
    spec = RunSpec(env='Hopper-v5', scale='smoke', run_dir=str(tmp_path / 'b'),
                   params_files=[str(user)])
    params = build_params(spec, ('protagonist',))
    assert params[node_key('teacher')]['env_options'] == [f'xml_file={hopper2.resolve()}']
    # ... and none at all without options (rcl cannot type an empty list).
    plain = build_params(RunSpec(env='Hopper-v5', scale='smoke', run_dir=str(tmp_path / 'c')),
                         ('protagonist',))
    assert all('env_options' not in v for v in plain.values())


def test_train_refuses_different_options_for_different_nodes(hopper2, tmp_path):
    from ued_ros.cli.train import RunSpec, build_params

    spec = RunSpec(env='Hopper-v5', scale='smoke', run_dir=str(tmp_path / 'a'),
                   env_options=[f'xml_file={hopper2}'],
                   overrides=['policy.env_options=["frame_skip=2"]'])
    with pytest.raises(ConfigError) as info:
        build_params(spec, ('protagonist',))
    text = str(info.value)
    assert 'env_options differ between nodes' in text and "['frame_skip=2']" in text
    assert f'--env-option [\'xml_file={hopper2.resolve()}\']' in text
    with pytest.raises(UnknownNameError, match="env option of Hopper-v5 .*'gear'"):
        build_params(RunSpec(env='Hopper-v5', scale='smoke', run_dir=str(tmp_path / 'b'),
                             env_options=['gear=2']), ('protagonist',))


def test_train_copies_the_model_into_the_run_and_resume_checks_it(hopper2, tmp_path):
    import json

    from ued_ros.cli.train import RunSpec, _check_run_model, _record_model, build_params, node_key

    run = tmp_path / 'run'
    spec = RunSpec(env='Hopper-v5', scale='smoke', run_dir=str(run),
                   env_options=[f'xml_file={hopper2}', 'frame_skip=2'])
    params = build_params(spec, ('protagonist',))
    record = _record_model(spec, run, params)
    copy = run / 'model' / 'hopper2.xml'
    assert copy.read_text() == HOPPER2
    assert (run / 'model' / 'parts' / 'floor.xml').read_text() == FLOOR
    assert spec.env_options == ['frame_skip=2', f'xml_file={copy}']
    assert params[node_key('simulator')]['env_options'] == spec.env_options
    assert record['path'] == str(copy) and record['source'] == str(hopper2.resolve())
    assert record['sha256'] == _sha(HOPPER2)
    # --resume: the model in RUN_DIR/model must still be the recorded one.
    (run / 'run.json').write_text(json.dumps({'model': record}))
    resumed = RunSpec(env='Hopper-v5', run_dir=str(run), resume=True,
                      env_options=list(spec.env_options))
    _check_run_model(resumed, run)
    copy.write_text(HOPPER2.replace('gear="150"', 'gear="160"'))
    with pytest.raises(ConfigError, match=f'was trained on model hopper2.xml sha256 '
                                          f'{_sha(HOPPER2)[:12]}.*--resume would now load '
                                          'hopper2.xml'):
        _check_run_model(resumed, run)
    # The env's own model: recorded (Gymnasium's hopper.xml), nothing copied.
    plain = RunSpec(env='Hopper-v5', scale='smoke', run_dir=str(tmp_path / 'p'))
    rec = _record_model(plain, tmp_path / 'p', build_params(plain, ('protagonist',)))
    assert rec['gymnasium_default'] and rec['name'] == 'hopper.xml'
    assert not (tmp_path / 'p' / 'model').exists()


def test_deploy_policy_runs_the_trained_model_and_refuses_another_by_name(hopper2, tmp_path):
    from ued_test_helpers import write_policy_checkpoint

    from ued_ros.core.env_options import model_path
    from ued_ros.robot.deploy import DeployController, DeployError, load_deploy_policy

    path = write_policy_checkpoint(tmp_path / 'policy_protagonist.pt', 'Hopper-v5', 'full',
                                   env_options=[f'xml_file={hopper2}',
                                                'healthy_z_range=0.5,5.0'])
    policy = load_deploy_policy(path)
    assert policy.interface.actuated == ('thigh', 'foot')
    assert policy.model['sha256'] == _sha(HOPPER2)
    assert policy.act(np.zeros(9)).shape == (2,)
    from ued_ros.robot.safety import SafetyConfig

    # The fall guard: the env's health rule with the trained options.
    ctl = DeployController(policy, safety=SafetyConfig())
    assert tuple(ctl.health_rule.options['healthy_z_range']) == (0.5, 5.0)
    ctl.health_rule.close()
    with pytest.raises(DeployError) as info:
        load_deploy_policy(path, env_options=[f'xml_file={model_path("Hopper-v5")}',
                                              'healthy_z_range=0.5,5.0'],
                           who='this deploy node was started with')
    assert f'trained on model hopper2.xml sha256 {_sha(HOPPER2)[:12]}' in str(info.value)
    assert 'this deploy node was started with hopper.xml sha256' in str(info.value)
    # An old checkpoint (no model recorded) still loads, on Gymnasium's model.
    old = load_deploy_policy(write_policy_checkpoint(tmp_path / 'old.pt'))
    assert old.model['gymnasium_default'] and old.interface.actuated == ('thigh_joint',
                                                                        'leg_joint',
                                                                        'foot_joint')


def test_options_without_a_model_keep_the_envs_schema():
    """Reward / termination / frame_skip options do not change model.opt or the physics: the
    level vector keeps the env's layout (Swimmer: viscosity, density, gear_scale, ...)."""
    from ued_ros.core.levels import level_space

    opts = parse_env_options('Swimmer-v5', ['ctrl_cost_weight=0.001'])
    space = level_space('Swimmer-v5', env_options=opts)
    assert space.params == level_space('Swimmer-v5').params
    assert space.names[:3] == ('viscosity', 'density', 'gear_scale')
    assert space.env_options == opts


def test_own_swimmer_model_reads_its_medium(tmp_path):
    """A Swimmer model in a thinner, denser medium: the level defaults are the model's
    ``<option viscosity density>``, in Swimmer's layout."""
    from ued_ros.core.env_options import model_path
    from ued_ros.core.levels import level_space

    text = model_path('Swimmer-v5').read_text()
    assert 'viscosity="0.1"' in text and 'density="4000"' in text
    xml = tmp_path / 'swimmer_oil.xml'
    xml.write_text(text.replace('viscosity="0.1"', 'viscosity="0.05"').replace(
        'density="4000"', 'density="900"'))
    space = level_space('Swimmer-v5', env_options=parse_env_options('Swimmer-v5',
                                                                    [f'xml_file={xml}']))
    assert space.names == level_space('Swimmer-v5').names
    assert space.spec('viscosity').default == pytest.approx(0.05)
    assert space.spec('density').default == pytest.approx(900.0)
    assert space.spec('density').train_high == pytest.approx(1170.0)
    assert space.varied == ('viscosity', 'gear_scale')
