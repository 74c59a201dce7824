"""What the wrappers of external inverse-kinematics libraries on ``urdf`` models share.

``pink`` and ``trac-ik`` call a library on the model's task frame; both solve a pose
problem where the model's task is a pose and free the orientation where it is a
position, and both are refused with one message when the robots extra is missing.
(A module whose name starts with ``_`` is not a plugin: discovery skips it.)
"""

from __future__ import annotations

import numpy as np

from rrbench.errors import Refused
from rrbench.manipulator import Manipulator


def has_orientation(model: Manipulator) -> bool:
    """Whether the task of ``model`` is a pose: its
    :meth:`~rrbench.manipulator.Manipulator.task_transform` maps task coordinates to a
    homogeneous frame (for a position task it raises)."""
    try:
        model.task_transform(np.zeros(model.task_dim))
    except (NotImplementedError, ValueError):
        return False
    return True


def missing_extra(plugin: str, distribution: str) -> Refused:
    """The refusal of ``plugin`` when ``distribution`` (of the robots extra) is not installed."""
    return Refused(plugin, f"{distribution} is not installed: pip install 'rrbench[robots]'")
