"""--resume of a run already trained to --steps writes status.json instead of training."""

import io
import json

from ued_ros.cli.run_spec import RunSpec
from ued_ros.cli.supervise import finish_trained
from ued_ros.core import checkpoint


def _run(tmp_path, steps):
    run = tmp_path / 'run'
    (run / 'checkpoints').mkdir(parents=True)
    checkpoint.save(run / 'checkpoints' / 'policy_protagonist.pt', {'steps': steps})
    return run


def test_a_run_stopped_after_its_last_checkpoint_is_finished_without_training(tmp_path):
    run = _run(tmp_path, 10000)
    out = io.StringIO()
    spec = RunSpec(env='Hopper-v5', algo='dr', steps=10000, resume=True, run_id='r1')
    assert finish_trained(spec, run, ('protagonist',), out) == 0
    status = json.loads((run / 'status.json').read_text())
    assert (status['exit_code'], status['state'], status['already_trained']) == \
        (0, 'finished', True)
    assert 'already at --steps 10000: nothing to train' in out.getvalue()


def test_a_run_with_steps_left_or_past_them_is_not_touched(tmp_path):
    run = _run(tmp_path, 4000)
    for steps in (10000, 2000):  # to train; or past --steps (preflight refuses that)
        spec = RunSpec(env='Hopper-v5', algo='dr', steps=steps, resume=True)
        assert finish_trained(spec, run, ('protagonist',), io.StringIO()) is None
    assert not (run / 'status.json').exists()
    empty = tmp_path / 'empty'
    (empty / 'checkpoints').mkdir(parents=True)  # no checkpoint yet
    assert finish_trained(RunSpec(env='Hopper-v5', algo='dr', steps=10000, resume=True),
                          empty, ('protagonist',), io.StringIO()) is None
