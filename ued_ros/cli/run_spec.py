"""What defines one ``ued-ros train`` run (:class:`RunSpec`), the node names and the exit codes
the supervisor and the nodes share."""

from __future__ import annotations

import pathlib
import sys
from dataclasses import dataclass, field

__all__ = ['EXIT_BAD_INPUT', 'EXIT_DISTURBED', 'EXIT_NUMERICAL', 'EXIT_STREAM_LOST', 'FATAL',
           'NODES', 'ONLY', 'RunSpec', 'node_key', 'params_dir']

NODES = ('simulator', 'policy', 'curriculum', 'teacher', 'recorder')


def params_dir() -> pathlib.Path:
    """The params/ folder: the source checkout's, else the installed share/ued_ros/params."""
    here = pathlib.Path(__file__).resolve().parents[2] / 'params'
    if here.is_dir():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory

        return pathlib.Path(get_package_share_directory('ued_ros')) / 'params'
    except Exception:  # noqa: BLE001 - fall through to the prefix guess
        return pathlib.Path(sys.prefix) / 'share' / 'ued_ros' / 'params'


def node_key(name: str) -> str:
    """Params-file key matching node ``name`` in any namespace."""
    return f'/**/{name}'


@dataclass
class RunSpec:
    """Everything that defines one training run."""

    env: str = 'Hopper-v5'
    """Gymnasium MuJoCo v5 environment id."""
    algo: str = 'dr'
    """Curriculum algorithm (registry name)."""
    steps: int = 20000
    """Env steps of the protagonist over all slots."""
    seed: int = 0
    """Seed of every node (slot i of a simulator uses seed + i)."""
    num_envs: int = 1
    """Env slots per simulator."""
    simulators: int = 1
    """Simulator processes per student (K): the policy learns from K x num_envs slots."""
    obs_mode: str = 'full'
    """Observation: 'full' (Gymnasium default) or 'proprioceptive' (deployable Ant/Humanoid)."""
    env_options: list[str] = field(default_factory=list)
    """Options of the env's constructor, ``NAME=VALUE`` each (``--env-option``: the model
    ``xml_file``, reward and termination options); after :func:`build_params` the checked
    texts (``xml_file`` absolute), after ``train`` those of the model's copy in RUN_DIR/model."""
    scale: str = 'small'
    """Preset of params/scales/<scale>.yaml applied before user files."""
    run_dir: str = ''
    """Run directory ('' = runs/<env>_<algo>_s<seed>)."""
    params_files: list[str] = field(default_factory=list)
    """User params files applied after the presets."""
    overrides: list[str] = field(default_factory=list)
    """node.param=value overrides applied last."""
    record: bool = True
    """Record the teacher and episode topics to a bag."""
    composed: bool = False
    """All nodes in one process instead of one process per node."""
    resume: bool = False
    """Continue an existing run directory from its checkpoints."""
    max_restarts: int = 3
    """Restarts per node before the run is given up."""
    sources: dict = field(default_factory=dict, repr=False)
    """(node, parameter) -> where the user set it (filled by :func:`build_params`)."""
    progress_period_s: float = 5.0
    """Seconds between progress lines."""
    run_id: str = ''
    """Run id ('' = a fresh ``<env>_<algo>_s<seed>_<6 hex>``; --resume keeps the run's)."""
    only: str = 'all'
    """Nodes started here: ``all``, ``simulators`` or ``learner`` (the rest; multi-host)."""


EXIT_BAD_INPUT = 2
"""Exit code of a node (or ``ued-ros``) that rejected its input."""
EXIT_NUMERICAL = 3
"""Exit code of a policy that hit a NaN/Inf loss or action (its last good checkpoint is kept)."""
EXIT_DISTURBED = 4
"""Exit code of a run whose streams were disturbed: foreign messages (another run in its
namespace), lost states, or simulator restarts that this supervisor did not cause."""
ONLY = ('all', 'simulators', 'learner')
"""Allowed ``--only`` values: every node, the simulators, or policy/teacher/curriculum/recorder."""
EXIT_STREAM_LOST = 5
"""Exit code of a policy that got no state for ``give_up_after_s`` (checkpoint saved)."""
FATAL = {EXIT_BAD_INPUT: 'rejected its input', EXIT_NUMERICAL: 'hit a numerical fault',
         EXIT_STREAM_LOST: 'lost its simulator stream (link or host gone; a checkpoint was '
                           'saved: continue with --resume)'}
