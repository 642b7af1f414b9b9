"""The plane at infinity of the rig from its projective motions (affine calibration).

Seed 001 Proposition 1 and Corollaries 1.1–1.2: the plane at infinity ``A = (aᵀ a)ᵀ`` is an
eigenvector of every normalised ``Hᵀ`` for the eigenvalue 1, so it is the common null vector of

    ( H₁₂ᵀ − I ; … ; Hₙ,ₙ₊₁ᵀ − I ) A = 0                                          (eq. 20)

from one general motion, ≥ 2 planar motions with distinct motion planes, or any mix. A single
family of planar motions (one axis direction, e.g. a turntable sweep) leaves a pencil of
solutions (eq. 19: every plane orthogonal to the axis) and pure translations have a 3-dimensional
eigenspace: both are refused with a message that names the motion still needed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import DegenerateInputError
from .motions import MotionType, ProjectiveMotion, conjugate

#: Ratio of the two smallest singular values of the eq. 20 stack above which the null space
#: counts as more than one-dimensional.
NULLITY_RATIO = 0.25
#: cos of the largest principal angle between two planar pencils (conditioned frame) above which
#: they count as the same: about 11 degrees, below the spread of noisy pencils of one family.
SAME_PENCIL_COS = 0.98
#: Rotations smaller than this (radians) give pencils too noisy to compare.
PENCIL_MIN_ROTATION_RAD = np.deg2rad(4.0)
#: Reweighted solutions of eq. 20 after the plain one (:func:`plane_at_infinity`).
REWEIGHT_PASSES = 3


def planar_pencil(H: np.ndarray, C: np.ndarray | None = None) -> np.ndarray:
    """Orthonormal basis (4, 2) of the 2-D eigenspace of Hᵀ for λ = 1 (eqs. 18–19) of a planar
    motion, in the conditioned frame of ``C`` when given."""
    _, _, vt = np.linalg.svd(conjugate(H, C).T - np.eye(4))
    return vt[-2:].T


def same_axis_direction(H1: np.ndarray, H2: np.ndarray, C: np.ndarray | None = None) -> bool:
    """Whether two planar motions share their rotation-axis direction (the same pencil of planes)."""
    s = np.linalg.svd(planar_pencil(H1, C).T @ planar_pencil(H2, C), compute_uv=False)
    return bool(s.min() > SAME_PENCIL_COS)


def _refusal(motions: Sequence[ProjectiveMotion], C: np.ndarray | None) -> str:
    rotating = [m for m in motions if m.type != MotionType.TRANSLATION]
    if not rotating:
        return (
            "every motion of the rig is a pure translation, which leaves the plane at infinity "
            "undetermined; capture at least one motion with a rotation (a general motion, or two "
            "planar motions about different axes)"
        )
    # one family: every rotating motion's pencil (its two least-determined planes, whatever the
    # noise made of its type) is the same pencil of planes orthogonal to one axis direction
    clear = [m for m in rotating if m.theta_rad > PENCIL_MIN_ROTATION_RAD] or rotating
    if all(same_axis_direction(clear[0].H, m.H, C) for m in clear[1:]):
        return (
            "every rotating motion of the rig is a planar motion about the same axis direction (one "
            "planar motion family, as a turntable sweep alone), which leaves a pencil of candidate "
            "planes at infinity; capture a planar motion about a second axis direction, or a general "
            "motion (rotation with a translation along its axis)"
        )
    return (
        "the motions of the rig do not determine the plane at infinity (the stacked Hᵀ − I of eq. 20 "
        "has a null space of dimension > 1); capture motions about more varied axes"
    )


def plane_at_infinity(
    motions: Sequence[ProjectiveMotion], C: np.ndarray | None = None, *, reweight: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """The plane at infinity A (4,) scaled so that A[3] = 1, and the singular values (4,) of eq. 20.

    Eq. 20 is solved in the conditioned frame of ``C`` (``motions.frame_conditioner``) when given:
    there the motions are C H C⁻¹, the plane A_c, and A = Cᵀ A_c. Pure translations are left out
    of the stack (their eigenspace has dimension 3, seed 001 §III). The plain solution, eq. 20 as
    the paper writes it, weighs every motion's four equations alike; with ``reweight`` (an
    addition to the paper, "reweighting") it is solved again ``REWEIGHT_PASSES`` times with each
    motion's block divided by the norm of its residual (Hᵀ − I) A at the previous solution, a
    weighted least squares on eq. 20. The returned singular values are those of the plain
    stack. Raises DegenerateInputError when the motions leave the plane undetermined.
    """
    rotating = [m for m in motions if m.type != MotionType.TRANSLATION]
    if not rotating:
        raise DegenerateInputError(_refusal(motions, C))
    A_stack = np.concatenate([conjugate(m.H, C).T - np.eye(4) for m in rotating])
    _, sv, vt = np.linalg.svd(A_stack)
    if sv[2] <= 0 or sv[3] / sv[2] > NULLITY_RATIO:
        raise DegenerateInputError(_refusal(motions, C))
    clear = [m for m in rotating if m.theta_rad > PENCIL_MIN_ROTATION_RAD] or rotating
    if all(m.type == MotionType.PLANAR for m in rotating) and all(
        same_axis_direction(clear[0].H, m.H, C) for m in clear[1:]
    ):
        raise DegenerateInputError(_refusal(motions, C))
    blocks = [conjugate(m.H, C).T - np.eye(4) for m in rotating]
    Ac = vt[-1]
    for _ in range(REWEIGHT_PASSES if reweight else 0):
        # the residual of a motion's block at the true plane is its noise δHᵀ A, whose size
        # differs between motions (their rotation, the tracks they share); dividing by the
        # residual's norm makes every motion count by its accuracy, not by its magnitude
        w = [1.0 / max(float(np.linalg.norm(B @ Ac)), 1e-12 * float(np.linalg.norm(B))) for B in blocks]
        Ac = np.linalg.svd(np.concatenate([wi * B for wi, B in zip(w, blocks, strict=True)]))[2][-1]
    A = Ac if C is None else C.T @ Ac
    if abs(A[3]) < 1e-12 * np.linalg.norm(A):
        raise DegenerateInputError(
            "the estimated plane at infinity passes through the left camera centre, which no real rig "
            "gives; the projective motions are wrong (check the matches)"
        )
    return A / A[3], sv
