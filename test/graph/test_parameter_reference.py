"""docs/PARAMETERS.md is what the nodes' descriptors say today (regenerate with the script)."""

import pathlib
import subprocess
import sys

import pytest

pytest.importorskip('rclpy')

pytestmark = pytest.mark.graph

REPO = pathlib.Path(__file__).resolve().parents[2]


def test_parameter_reference_is_current(ros_env):
    res = subprocess.run([sys.executable, str(REPO / 'scripts' / 'gen_param_reference.py'),
                          '--check'], env=ros_env, capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, (
        'docs/PARAMETERS.md differs from the nodes\' parameter descriptors; run '
        f'scripts/gen_param_reference.py and commit it\n{res.stdout}{res.stderr}')
