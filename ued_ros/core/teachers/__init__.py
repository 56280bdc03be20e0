"""Curriculum algorithms (teachers); importing this package registers every built-in one.

Registered here, unconditionally: 'dr', 'plr', 'plr_robust', 'accel', 'paired', 'repaired',
'clutr' and 'sfl' (Sampling For Learnability, beyond the paper). A teacher module that fails to
import fails this import with its real error (a teacher never silently goes missing from the
registry).
"""

from ued_ros.core.teachers import clutr, level_buffer, paired, repaired
from ued_ros.core.teachers.base import (
    ANTAGONIST,
    EpisodeOutcome,
    PROTAGONIST,
    Proposal,
    REGISTRY,
    Teacher,
    TeacherEvent,
    algorithm_names,
    make_teacher,
    register,
)
from ued_ros.core.teachers.dr import DomainRandomization
from ued_ros.core.teachers.sfl import SFL, SFLConfig
from ued_ros.core.teachers.plr import (
    ACCEL,
    ACCELConfig,
    PLR,
    PLRConfig,
    RobustPLR,
    RobustPLRConfig,
)

__all__ = [
    'ANTAGONIST',
    'PROTAGONIST',
    'EpisodeOutcome',
    'Proposal',
    'REGISTRY',
    'Teacher',
    'TeacherEvent',
    'algorithm_names',
    'make_teacher',
    'register',
    'level_buffer',
    'paired',
    'repaired',
    'clutr',
    'DomainRandomization',
    'PLR',
    'PLRConfig',
    'RobustPLR',
    'RobustPLRConfig',
    'ACCEL',
    'ACCELConfig',
    'SFL',
    'SFLConfig',
]
