"""Reading the configuration: a TOML file read and validated into its model, one
message for the first bad field (the file, the field, the allowed range), and the
resolved config written back as plain data or TOML."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from ..errors import ConfigError
from .aamr import AamrConfig
from .base import CONFIG_DIR
from .controllers import ControllersConfig
from .robot import PER_MODE_KEYS
from .sensors import VehicleSensorsConfig

M = TypeVar("M", bound=BaseModel)

DEFAULT_FILES: dict[str, tuple[str, type[BaseModel]]] = {
    "laurel": ("laurel.toml", VehicleSensorsConfig),
    "aamr": ("aamr.toml", AamrConfig),
    "controllers": ("controllers.toml", ControllersConfig),
}


def _field_info(model: type[BaseModel], loc: tuple[Any, ...]):
    """The pydantic FieldInfo at ``loc`` (None where the path leaves the models)."""
    info = None
    current: Any = model
    for part in loc:
        if isinstance(part, int) or not (
            isinstance(current, type) and issubclass(current, BaseModel)
        ):
            continue
        info = current.model_fields.get(part)
        if info is None:
            return None
        current = info.annotation
    return info


def _allowed_range(info) -> str:
    if info is None:
        return ""
    lo = hi = None
    lo_open = hi_open = False
    for m in info.metadata:
        if getattr(m, "ge", None) is not None:
            lo = m.ge
        if getattr(m, "gt", None) is not None:
            lo, lo_open = m.gt, True
        if getattr(m, "le", None) is not None:
            hi = m.le
        if getattr(m, "lt", None) is not None:
            hi, hi_open = m.lt, True
    if lo is None and hi is None:
        return ""
    left = ("(" if lo_open else "[") + ("-inf" if lo is None else f"{lo:g}")
    right = ("inf" if hi is None else f"{hi:g}") + (")" if hi_open else "]")
    return f" (allowed range {left}, {right})"


def format_validation_error(path: Path | str, model: type[BaseModel], err: ValidationError) -> str:
    """One message naming the file, the first bad field and the allowed range."""
    e = err.errors()[0]
    loc = tuple(e.get("loc", ()))
    field = ".".join(str(p) for p in loc) or "(top level)"
    msg = e.get("msg", "invalid value")
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    # A check across sections (a whole file's) names its field first: "robot.mass_kg: ...".
    named = re.match(r"([a-z_]+(?:\.[a-z_0-9]+)+): (.*)", msg, re.S) if not loc else None
    if named:
        field, msg = named.groups()
    got = e.get("input")
    got_s = "" if isinstance(got, dict) else f", got {got!r}"
    more = f" (and {len(err.errors()) - 1} more problems)" if len(err.errors()) > 1 else ""
    return f"{path}: {field}: {msg}{got_s}{_allowed_range(_field_info(model, loc))}{more}"


def validate_config(data: dict[str, Any], model: type[M], source: Path | str) -> M:
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(source, model, err)) from None


# A TOML file (a config, dataset.toml) is a few kilobytes: a bigger one is not one.
MAX_TOML_BYTES = 16 << 20


def read_toml(path: Path | str) -> dict[str, Any]:
    path = Path(path)
    try:
        if path.exists() and not path.is_dir() and not path.is_file():
            raise ConfigError(f"{path}: not a regular file (a FIFO or device?), not a TOML file")
        with path.open("rb") as fh:
            raw = fh.read(MAX_TOML_BYTES + 1)
        if len(raw) > MAX_TOML_BYTES:
            raise ConfigError(f"{path}: larger than {MAX_TOML_BYTES >> 20} MB, not a TOML file")
        return tomllib.loads(raw.decode("utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: a folder, not a TOML file") from None
    except OSError as err:
        raise ConfigError(f"{path}: cannot read it ({err.strerror or err})") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not UTF-8 text (byte {err.start})") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None


def load_config(path: Path | str, model: type[M]) -> M:
    return validate_config(read_toml(path), model, path)


def load_named(name: str, path: Path | str | None = None):
    """Load config ``name`` ('laurel', 'aamr', 'controllers') from ``path`` or the bundled
    configs/ (:data:`CONFIG_DIR`)."""
    fname, model = DEFAULT_FILES[name]
    return load_config(path if path is not None else CONFIG_DIR / fname, model)


def to_plain(cfg: BaseModel) -> dict[str, Any]:
    """The resolved config as plain JSON/TOML-serialisable data."""
    return cfg.model_dump(mode="json")


def without_none(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: without_none(v) for k, v in d.items() if v is not None}
    return d


def to_toml(cfg: BaseModel) -> str:
    """``cfg`` as TOML; a setting that is unset (None) is left out, as in configs/ (TOML
    has no null), so the text loads back to the same config."""
    import tomli_w

    data = without_none(to_plain(cfg))
    contact = data.get("contact") if isinstance(cfg, AamrConfig) else None
    if contact is not None and contact.get("model") == "tyres":
        for key in PER_MODE_KEYS:  # refused with the tyres: they follow from them
            contact.pop(key, None)
    return tomli_w.dumps(data)
