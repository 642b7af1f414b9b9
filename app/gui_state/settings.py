"""Per-user settings of the desktop application: where they live, what they hold, read and write.

The folders follow the XDG base directory specification (``$XDG_CONFIG_HOME/rigcal``, default
``~/.config/rigcal``; ``$XDG_STATE_HOME/rigcal``, default ``~/.local/state/rigcal``, for the log
file), behind :func:`config_dir` and :func:`state_dir` so that one place changes if the folders
are ever taken from a library. Settings are a small YAML file, read with the safe loader; a file
that cannot be read is named in a :class:`SettingsError` and can simply be deleted.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from rigcal.calib.errors import FileFormatError
from rigcal.calib.io.atomic import atomic_write_text

APP_NAME = "rigcal"
SETTINGS_FILE = "settings.yaml"
LOG_FILE = "rigcal-gui.log"
SETTINGS_VERSION = 1


class SettingsError(FileFormatError):
    """The settings file exists but is not a settings mapping."""


def _xdg(var: str, default: str) -> Path:
    # XDG says a relative value is invalid and must be ignored
    value = os.environ.get(var, "")
    base = Path(value) if value and Path(value).is_absolute() else Path.home() / default
    return base / APP_NAME


def config_dir() -> Path:
    """The user's configuration folder of rigcal (``$XDG_CONFIG_HOME/rigcal`` or ``~/.config/rigcal``)."""
    return _xdg("XDG_CONFIG_HOME", ".config")


def state_dir() -> Path:
    """The user's state folder of rigcal (``$XDG_STATE_HOME/rigcal`` or ``~/.local/state/rigcal``):
    logs and other things worth keeping between runs but not worth backing up."""
    return _xdg("XDG_STATE_HOME", ".local/state")


def data_dir() -> Path:
    """The user's data folder of rigcal (``$XDG_DATA_HOME/rigcal`` or ``~/.local/share/rigcal``):
    where new sessions go unless the settings name another ``session_root``."""
    return _xdg("XDG_DATA_HOME", ".local/share")


def settings_path() -> Path:
    return config_dir() / SETTINGS_FILE


def log_path() -> Path:
    return state_dir() / LOG_FILE


@dataclass
class Settings:
    """What the application remembers between runs. Paths are strings as the user chose them."""

    last_session: str = ""
    session_root: str = ""
    camera_spec: str = "sim:stereo"
    stage_spec: str = "sim:turntable"
    plan_path: str = ""
    method: str = "bundle"
    model: str = "auto"
    export_formats: list[str] = field(default_factory=lambda: ["rigcal", "opencv", "ros", "kalibr", "json"])
    reopen_last_session: bool = True
    jog_step: dict[str, float] = field(default_factory=dict)
    window: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"settings_version": SETTINGS_VERSION, **asdict(self)}

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = SETTINGS_FILE) -> Settings:
        """Known fields are taken (with their type checked), unknown ones ignored: a newer
        rigcal's settings file still opens in an older one."""
        out: dict[str, Any] = {}
        defaults = cls()
        for f in fields(cls):
            if f.name not in d:
                continue
            value, default = d[f.name], getattr(defaults, f.name)
            if not isinstance(value, type(default)):
                raise SettingsError(
                    f"{source}: setting {f.name} should be a {type(default).__name__}, found {value!r}; "
                    "fix it or delete the file to start from the defaults"
                )
            out[f.name] = value
        return cls(**out)


def load_settings(path: str | os.PathLike[str] | None = None) -> Settings:
    """The settings in ``path`` (default :func:`settings_path`); defaults when there is no file."""
    p = Path(path) if path is not None else settings_path()
    if not p.is_file():
        return Settings()
    from rigcal.calib.errors import FileFormatError
    from rigcal.calib.io.yamlsafe import load_yaml

    try:
        data = load_yaml(p.read_text(encoding="utf-8"), str(p))
    except (OSError, UnicodeDecodeError) as e:
        raise SettingsError(f"{p}: cannot be read ({e}); delete it to start from the defaults") from e
    except FileFormatError as e:
        raise SettingsError(f"{p}: cannot be read ({str(e).removeprefix(f'{p}: ')}); "
                            "delete it to start from the defaults") from None
    if data is None:
        return Settings()
    if not isinstance(data, dict):
        raise SettingsError(f"{p}: expected a mapping of settings, found {type(data).__name__}; "
                            "delete it to start from the defaults")
    return Settings.from_dict(data, str(p))


def save_settings(settings: Settings, path: str | os.PathLike[str] | None = None) -> Path:
    """Write ``settings`` atomically to ``path`` (default :func:`settings_path`); returns the path."""
    p = Path(path) if path is not None else settings_path()
    p.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(p, yaml.safe_dump(settings.to_dict(), sort_keys=False))
    return p
