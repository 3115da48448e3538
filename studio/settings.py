"""One typed settings object holding every parameter of the pipeline, with its default documented.

The browser edits it, sessions store it, the CLI loads it from JSON (``--settings FILE``). Each
section lives beside the code it configures; this module composes them. Unknown keys and values out of
range are :class:`studio.errors.SettingsError` with the field's name and allowed range.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from studio.errors import SettingsError
from studio.perception.contact import ContactSettings
from studio.perception.handpose.stage import HandPoseSettings
from studio.perception.hands import HandSettings
from studio.perception.objects import ObjectSettings
from studio.perception.tongs import TongsSettings
from studio.perception.trajectory import TrajectorySettings


class PerceptionSettings(BaseModel):
    """Everything extraction depends on."""

    model_config = ConfigDict(extra="forbid")
    hands: HandSettings = Field(default_factory=HandSettings)
    handpose: HandPoseSettings = Field(default_factory=HandPoseSettings)
    objects: ObjectSettings = Field(default_factory=ObjectSettings)
    contact: ContactSettings = Field(default_factory=ContactSettings)
    trajectory: TrajectorySettings = Field(default_factory=TrajectorySettings)
    tongs: TongsSettings = Field(default_factory=TongsSettings)
    tag_size: float | None = Field(None, gt=0.0, le=1.0, description="tag side in metres; None = meta.json's tag_size")
    tags: bool | None = Field(None, description="detect AprilTags: None = when a tag has a size (the "
                              "settings' or meta.json's tag_size / tag_sizes) or the task is 'tongs'")


class Settings(BaseModel):
    """All settings of the studio."""

    model_config = ConfigDict(extra="forbid")
    perception: PerceptionSettings = Field(default_factory=PerceptionSettings)


def _error(e: ValidationError) -> SettingsError:
    parts = []
    for err in e.errors():
        loc = ".".join(str(x) for x in err["loc"])
        parts.append(f"{loc}: {err['msg']}")
    return SettingsError("invalid settings: " + "; ".join(parts))


def parse_settings(data: dict[str, Any] | None) -> Settings:
    """Settings from a (possibly partial) dictionary; missing fields take their defaults."""
    try:
        return Settings.model_validate(data or {})
    except ValidationError as e:
        raise _error(e) from None


def load_settings(path: str | Path | None) -> Settings:
    """Settings from a JSON file, or the defaults when ``path`` is None."""
    if path is None:
        return Settings()
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise SettingsError(f"{p}: no such settings file") from None
    except (OSError, ValueError) as e:
        raise SettingsError(f"{p}: not valid JSON ({e}); fix the file or drop --settings") from None
    return parse_settings(data)
