"""Per-user settings: XDG folders, defaults, exact round trip, clear errors on bad files."""

from __future__ import annotations

from pathlib import Path

import pytest

from rigcal.app.gui_state.settings import (
    Settings,
    SettingsError,
    config_dir,
    load_settings,
    log_path,
    save_settings,
    settings_path,
    state_dir,
)


def test_folders_follow_xdg(user_dirs):
    assert config_dir() == user_dirs["config"] / "rigcal"
    assert state_dir() == user_dirs["state"] / "rigcal"
    assert settings_path() == user_dirs["config"] / "rigcal" / "settings.yaml"
    assert log_path().parent == user_dirs["state"] / "rigcal"


def test_relative_xdg_value_is_ignored(monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("XDG_CONFIG_HOME", "relative/dir")
    monkeypatch.delenv("XDG_STATE_HOME", raising=False)
    assert config_dir() == tmp_path / ".config" / "rigcal"
    assert state_dir() == tmp_path / ".local" / "state" / "rigcal"


def test_defaults_without_a_file(user_dirs):
    s = load_settings()
    assert s == Settings()
    assert s.camera_spec == "sim:stereo" and s.method == "bundle"


def test_round_trip(user_dirs):
    s = Settings(last_session="/data/s1", camera_spec="v4l2:/dev/video2", method="tsai", model="fisheye",
                 export_formats=["ros"], jog_step={"A": 2.5}, window={"width": 900, "height": 700})
    p = save_settings(s)
    assert p == settings_path() and p.is_file()
    assert load_settings() == s


def test_unknown_fields_are_ignored(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("settings_version: 7\nfuture_option: 3\nmodel: rational\n")
    assert load_settings(p).model == "rational"


@pytest.mark.parametrize("text, words", [
    ("- a\n- b\n", ["expected a mapping", "delete it"]),
    ("method: [1, 2\n", ["cannot be read", "delete it"]),
    ("jog_step: 3\n", ["jog_step", "dict", "delete the file"]),
])
def test_bad_file_names_file_and_remedy(tmp_path: Path, text, words):
    p = tmp_path / "s.yaml"
    p.write_text(text)
    with pytest.raises(SettingsError) as e:
        load_settings(p)
    assert str(p) in str(e.value)
    for w in words:
        assert w in str(e.value)
