"""The camera-model protocol that every model implements and every solver relies on.

Pixels ``q = (u, v)`` = (column, row), (0, 0) the centre of the top-left pixel. Camera frame:
x right, y down, z forward. Points in metres.

A model is immutable: a named flat parameter vector plus the image size. Solvers move
through parameter space with :meth:`CameraModel.with_params`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar, Self

import numpy as np

from ..errors import ModelInputError


def as_points(p: Any, dim: int, what: str) -> np.ndarray:
    """Validate and convert to a float64 (N, dim) array; raise ModelInputError otherwise."""
    a = np.asarray(p, dtype=float)
    if a.ndim == 1 and a.shape[0] == dim:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != dim:
        raise ModelInputError(f"{what} must have shape (N, {dim}), got {np.shape(p)}")
    if not np.all(np.isfinite(a)):
        raise ModelInputError(f"{what} contains NaN or infinity")
    return a


def exact_values(
    what: str, names: tuple[str, ...], values: dict[str, float], extra: str = "unknown"
) -> np.ndarray:
    """The values named ``names``, in that order, as a float vector.

    Raises ModelInputError, naming ``what`` (the model), when a name is missing or a value is
    named that is not among ``names`` (listed after the word ``extra``).
    """
    missing = [n for n in names if n not in values]
    unknown = sorted(set(values) - set(names))
    if missing or unknown:
        raise ModelInputError(f"{what} needs exactly {' '.join(names)}; missing {missing}, {extra} {unknown}")
    return np.array([float(values[n]) for n in names])


class CameraModel(ABC):
    """One camera's intrinsic model: projection, back-projection, Jacobians, parameters."""

    #: The model's name in files (``"pinhole-opencv"``, ``"kannala-brandt"``, ...).
    name: ClassVar[str]
    #: True when every ray passes through the origin of the camera frame.
    central: ClassVar[bool] = True
    #: calibration.yaml key of :meth:`options` (a model whose text names them may choose its own,
    #: e.g. Tsai's ``sensor``); under ``options`` only the non-default ones are written
    options_key: ClassVar[str] = "options"

    def __init__(self, image_size: tuple[int, int], params: np.ndarray) -> None:
        w, h = (int(v) for v in image_size)
        if w <= 0 or h <= 0:
            raise ModelInputError(f"image size must be positive (width, height), got {image_size}")
        params = np.asarray(params, dtype=float).reshape(-1)
        if params.shape[0] != len(self.param_names):
            raise ModelInputError(
                f"{self.name} takes {len(self.param_names)} parameters {self.param_names}, "
                f"got {params.shape[0]}"
            )
        if not np.all(np.isfinite(params)):
            raise ModelInputError(f"{self.name} parameters contain NaN or infinity")
        self.image_size: tuple[int, int] = (w, h)
        self._params = params.copy()
        self._params.flags.writeable = False

    # --- parameters -------------------------------------------------------------------
    @property
    @abstractmethod
    def param_names(self) -> tuple[str, ...]:
        """Names of the flat parameter vector, in order."""

    @property
    def intrinsic_names(self) -> tuple[str, ...]:
        """The parameters stored under ``intrinsics:`` in calibration.yaml."""
        return tuple(n for n in self.param_names if n not in self.distortion_names)

    @property
    def distortion_names(self) -> tuple[str, ...]:
        """The parameters stored under ``distortion:`` in calibration.yaml."""
        return ()

    @property
    def params(self) -> np.ndarray:
        """The flat parameter vector (P,), read-only."""
        return self._params

    def param(self, name: str) -> float:
        return float(self._params[self.param_names.index(name)])

    def params_dict(self) -> dict[str, float]:
        return {n: float(v) for n, v in zip(self.param_names, self._params)}

    def with_params(self, params: np.ndarray) -> CameraModel:
        """The same model with another parameter vector (P,)."""
        return self._replace(params)

    @abstractmethod
    def _replace(self, params: np.ndarray) -> CameraModel:
        """A new instance of the same model and options with ``params``."""

    def options(self) -> dict[str, Any]:
        """Structural options beyond the parameters (e.g. which distortion terms exist).

        ``type(m).from_values(m.image_size, m.params_dict(), **m.options())`` rebuilds ``m``.
        """
        return {}

    @classmethod
    @abstractmethod
    def from_values(
        cls, image_size: tuple[int, int], values: dict[str, float], **options: Any
    ) -> CameraModel:
        """Build from named values (as calibration.yaml stores them) and structural options."""

    @classmethod
    @abstractmethod
    def example(cls) -> CameraModel:
        """A typical instance, for the conformance suite, benchmarks and demos."""

    # --- geometry ---------------------------------------------------------------------
    @abstractmethod
    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Points in the camera frame (N, 3) -> pixels (N, 2)."""

    @abstractmethod
    def project_jacobians(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels (N, 2), d q / d p_cam (N, 2, 3), d q / d params (N, 2, P)."""

    @abstractmethod
    def unproject(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) -> ray origins (N, 3) and unit directions (N, 3) in the camera frame.

        Origins are zero for a central model. Directions point into the scene.
        """

    def equivalents(self) -> dict[str, dict[str, float]]:
        """Derived values written beside the parameters for readers of the file (never read back),
        e.g. Tsai's equivalent pinhole ``{"pinhole": {"fx": …, "fy": …}}``."""
        return {}

    def K(self) -> np.ndarray:
        """3x3 camera matrix of the model's linear part (models that have one)."""
        raise ModelInputError(f"{self.name} has no camera matrix")

    def __repr__(self) -> str:
        ps = ", ".join(f"{n}={v:.6g}" for n, v in self.params_dict().items())
        return f"{type(self).__name__}({self.image_size}, {ps})"


class FocalModel(CameraModel):
    """A model whose parameters are ``fx fy cx cy`` (pixels) and then its own fixed terms.

    The names come from the class-level :attr:`NAMES`; the terms after the first four are stored
    under ``distortion:``. Such a model takes no structural options.
    """

    #: The flat parameter vector's names, in order, starting with ``fx fy cx cy``.
    NAMES: ClassVar[tuple[str, ...]]

    def __init__(self, image_size: tuple[int, int], params: np.ndarray) -> None:
        super().__init__(image_size, params)
        fx, fy = self._params[:2]
        if not (fx > 0 and fy > 0):
            raise ModelInputError(f"{self.name} focal lengths must be positive pixels, got fx={fx}, fy={fy}")

    @property
    def param_names(self) -> tuple[str, ...]:
        return self.NAMES

    @property
    def distortion_names(self) -> tuple[str, ...]:
        return self.NAMES[4:]

    def _replace(self, params: np.ndarray) -> Self:
        return type(self)(self.image_size, params)

    @classmethod
    def from_values(cls, image_size: tuple[int, int], values: dict[str, float], **options: Any) -> Self:
        """Build from the values of :attr:`NAMES` by name; any option is refused."""
        if options:
            raise ModelInputError(f"{cls.name} takes no options, got {sorted(options)}")
        return cls(image_size, exact_values(cls.name, cls.NAMES, values))

    def K(self) -> np.ndarray:
        fx, fy, cx, cy = self._params[:4]
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


_REGISTRY: dict[str, type[CameraModel]] = {}


def register_model(cls: type[CameraModel]) -> type[CameraModel]:
    """Class decorator: make a model available by its ``name`` to files and the CLI."""
    _REGISTRY[cls.name] = cls
    return cls


def model_class(name: str) -> type[CameraModel]:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ModelInputError(
            f"unknown camera model {name!r}; known: {', '.join(sorted(_REGISTRY))}"
        ) from None


def known_models() -> list[str]:
    return sorted(_REGISTRY)
