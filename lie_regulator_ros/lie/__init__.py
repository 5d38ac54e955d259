"""
Matrix Lie groups SO(3), SE(2), SE(3), SL(3): pure numpy, batched over leading axes.

Notation of the paper (Section 2): ``hat`` = mrp, ``vee`` = vrp, ``adjoint`` = Ad,
``project_to_algebra`` = P_g, ``duplication`` = D (vec(U) = D vrp(U), vec column-major),
``q`` = Q_g = D^T D. Each group is a module (:mod:`.so3`, :mod:`.se2`, :mod:`.se3`,
:mod:`.sl3`) with module-level functions, and a :class:`MatrixLieGroup` object
(``SO3``, ``SE2``, ``SE3``, ``SL3``, or ``get_group('SO(3)')``) bundling them, so that
the general regulator can take the group as a parameter.
"""

from typing import Dict, Union

import numpy as np
from numpy.typing import ArrayLike

from . import base, se2, se3, sl3, so3
from .base import MatrixLieGroup

__all__ = [
    'GROUPS',
    'MatrixLieGroup',
    'SE2',
    'SE3',
    'SL3',
    'SO3',
    'base',
    'check_in_group',
    'get_group',
    'se2',
    'se3',
    'sl3',
    'so3',
]

SO3: MatrixLieGroup = so3.GROUP
SE2: MatrixLieGroup = se2.GROUP
SE3: MatrixLieGroup = se3.GROUP
SL3: MatrixLieGroup = sl3.GROUP

#: Canonical name -> group.
GROUPS: Dict[str, MatrixLieGroup] = {g.name: g for g in (SO3, SE2, SE3, SL3)}


def get_group(name: Union[str, MatrixLieGroup]) -> MatrixLieGroup:
    """
    Return the group called ``name``: 'SO3', 'so3', 'SO(3)', 'se(2)', 'SL_3', ...

    Case, parentheses, spaces, '_' and '-' are ignored; a MatrixLieGroup is returned as
    is. Raises ValueError listing the allowed names for anything else.
    """
    if isinstance(name, MatrixLieGroup):
        return name
    if isinstance(name, str):
        key = name.upper()
        for ch in '() _-':
            key = key.replace(ch, '')
        group = GROUPS.get(key)
        if group is not None:
            return group
    allowed = ', '.join(GROUPS)
    raise ValueError(f'unknown Lie group {name!r}: expected one of {allowed} '
                     f"(case-insensitive, parentheses optional, e.g. 'SO(3)' or 'so3')")


def check_in_group(x: ArrayLike, group: Union[str, MatrixLieGroup], name: str = 'X',
                   tol: float = 1e-6) -> np.ndarray:
    """
    Validate that ``x`` (..., n, n) is an element of ``group`` and return it as float64.

    ``group`` is a MatrixLieGroup or a name accepted by :func:`get_group` ('SO3', 'SE(3)',
    ...).  Equivalent to ``get_group(group).check_element(x, name, tol)``.
    """
    return get_group(group).check_element(x, name=name, tol=tol)
