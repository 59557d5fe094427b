"""TOML loading and validation with messages naming the file, the key and the reason.

Presets ship inside the package under ``redins/presets/<kind>/<name>.toml`` and can be
named (``"tg100-like"``) or given as a path.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from redins.core.errors import ConfigError

M = TypeVar("M", bound=BaseModel)


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a missing or unparsable file raises ConfigError naming it."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{p}: file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:  # binary content: not a TOML text at all
        raise ConfigError(f"{p}: not valid TOML: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, expected a TOML file") from None


def validate(model: type[M], data: dict[str, Any], source: str | Path) -> M:
    """Validate ``data`` against a pydantic model; errors name source, key path and reason."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            key = ".".join(str(part) for part in err["loc"]) or "(top level)"
            lines.append(f"{source}: key '{key}': {err['msg']}")
        raise ConfigError("\n".join(lines)) from None


def preset_names(kind: str) -> list[str]:
    """Names of the presets of one kind shipped with the package (e.g. 'sensors')."""
    root = resources.files("redins") / "presets" / kind
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def preset_path(kind: str, name_or_path: str | Path) -> Path:
    """Resolve a shipped preset name or a user path to a TOML file path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.is_file():
        if not p.exists():
            raise ConfigError(f"{p}: file not found")
        return p
    cand = resources.files("redins") / "presets" / kind / f"{name_or_path}.toml"
    if not cand.is_file():
        raise ConfigError(
            f"unknown {kind} preset '{name_or_path}'; shipped presets: {', '.join(preset_names(kind))}"
        )
    return Path(str(cand))


def load_model(model: type[M], kind: str, name_or_path: str | Path) -> M:
    """Load and validate a shipped preset or a user TOML file."""
    path = preset_path(kind, name_or_path)
    return validate(model, load_toml(path), path)
