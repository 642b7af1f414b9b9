"""rigcal's application layer: command line, desktop program, services, capture, outputs, demos."""

from typing import Any


def __getattr__(name: str) -> Any:
    # the version is read from the installed distribution only when asked for: reading package
    # metadata costs more than the rest of the command line's start-up
    if name == "__version__":
        from importlib.metadata import PackageNotFoundError, version

        try:
            return version("rigcal")
        except PackageNotFoundError:  # running from a source tree that is not installed
            return "0+unknown"
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
