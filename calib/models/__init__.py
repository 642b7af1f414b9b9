"""Camera models behind one protocol (:class:`CameraModel`).

Importing this package registers every model with :func:`model_class`.
"""

from .base import CameraModel, known_models, model_class, register_model
from .double_sphere import DoubleSphere
from .eucm import EUCM
from .kannala_brandt import KannalaBrandt
from .omnidir import Omnidir
from .pinhole import PinholeOpenCV
from .tsai import TsaiModel

__all__ = [
    "EUCM",
    "CameraModel",
    "DoubleSphere",
    "KannalaBrandt",
    "Omnidir",
    "PinholeOpenCV",
    "TsaiModel",
    "known_models",
    "model_class",
    "register_model",
]
from .generic_central import GenericCentral as GenericCentral  # noqa: E402
from .generic_noncentral import GenericNoncentral as GenericNoncentral  # noqa: E402
from .jks_nonlinear import JKSNonlinear as JKSNonlinear  # noqa: E402
