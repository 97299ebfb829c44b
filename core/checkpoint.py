"""Model checkpoints: a folder with ``config.json`` and ``model.safetensors``.

``config.json`` holds everything needed to rebuild the model alone: its kind
(``"evaluator"``, ``"autoencoder"``, ...), the format version, the model's
config dataclass as a dict, and whatever else the model needs at inference
(normalisation statistics, label names, skeleton).  The weights are a flat
safetensors file, so nothing is unpickled (Blender loads these too).  A
``README.md`` model card sits beside them when the checkpoint is shipped.

Writes go to a temporary folder that replaces the target only when complete,
so an interrupted save keeps the previous checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
from typing import TYPE_CHECKING, Any

from core.errors import CheckpointError, ConfigError

if TYPE_CHECKING:  # torch is needed only by the functions that read or write weights
    import torch

FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
CARD_FILE = "README.md"

#: Where the shipped checkpoints live (``models/<kind>`` at the repository root).
MODELS_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "models")


def shipped(kind: str) -> str:
    """Folder of the checkpoint of ``kind`` that ships with the project."""
    return os.path.join(MODELS_DIR, kind)


def save_checkpoint(folder: str | os.PathLike, kind: str, config: dict[str, Any],
                    tensors: dict[str, torch.Tensor], card: str | None = None) -> None:
    """Write ``config.json`` (+ kind, format version), the weights and a model card."""
    from safetensors.torch import save_file

    folder = os.fspath(folder)
    parent = os.path.dirname(os.path.abspath(folder))
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".ckpt-", dir=parent)
    try:
        flat = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
        save_file(flat, os.path.join(tmp, WEIGHTS_FILE), metadata={"kind": kind})
        config = {k: v for k, v in config.items() if k != "weights_sha256"}
        meta = {"kind": kind, "format_version": FORMAT_VERSION, **config, "weights_sha256": weights_sha256(tmp)}
        with open(os.path.join(tmp, CONFIG_FILE), "w") as fh:
            json.dump(meta, fh, indent=1)
        if card is not None:
            with open(os.path.join(tmp, CARD_FILE), "w") as fh:
                fh.write(card)
        elif os.path.exists(os.path.join(folder, CARD_FILE)):
            shutil.copy2(os.path.join(folder, CARD_FILE), os.path.join(tmp, CARD_FILE))
        os.chmod(tmp, 0o755)  # mkdtemp makes it private; a checkpoint is for everyone who can read the repo
        for name in os.listdir(tmp):
            os.chmod(os.path.join(tmp, name), 0o644)
        old = None
        if os.path.exists(folder):
            old = tempfile.mkdtemp(prefix=".ckpt-old-", dir=parent)
            os.rmdir(old)
            os.replace(folder, old)
        os.replace(tmp, folder)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def read_config(folder: str | os.PathLike, kind: str) -> dict[str, Any]:
    """The ``config.json`` of the checkpoint of ``kind`` in ``folder``, read without torch (the add-on's
    panel shows a model's defaults before torch is loaded)."""
    path = os.path.join(os.fspath(folder), CONFIG_FILE)
    try:
        with open(path) as fh:
            meta = json.load(fh)
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint folder {folder} has no {CONFIG_FILE}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CheckpointError(f"{path} is not valid JSON ({err}); the checkpoint is corrupt") from None
    if not isinstance(meta, dict) or meta.get("kind") != kind:
        got = meta.get("kind") if isinstance(meta, dict) else None
        raise CheckpointError(f"{folder} holds a {got!r} checkpoint, not {kind!r}")
    return meta


def load_checkpoint(folder: str | os.PathLike, kind: str) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """``(config, tensors)`` of the checkpoint in ``folder``, its weights checked against the
    sha256 that ``config.json`` records (``config["weights_sha256"]``; a checkpoint older than the
    hash gets it computed).

    Raises:
        CheckpointError: the folder or a file is missing, unreadable, holds another kind of
            model or format, or its weights are not the ones its config records.
    """
    import hashlib

    from safetensors import SafetensorError
    from safetensors.torch import load as load_bytes

    folder = os.fspath(folder)
    if not os.path.isdir(folder):
        raise CheckpointError(f"checkpoint folder {folder} does not exist")
    cfg_path = os.path.join(folder, CONFIG_FILE)
    w_path = os.path.join(folder, WEIGHTS_FILE)
    for path in (cfg_path, w_path):
        if not os.path.isfile(path):
            raise CheckpointError(f"checkpoint folder {folder} has no {os.path.basename(path)}")
    meta = read_config(folder, kind)
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{folder} has checkpoint format {meta.get('format_version')}; "
                              f"this version reads format {FORMAT_VERSION}")
    try:
        with open(w_path, "rb") as fh:  # read once: hashed and parsed from the same bytes
            data = fh.read()
    except OSError as err:
        raise CheckpointError(f"{w_path} cannot be read ({err})") from None
    have = hashlib.sha256(data).hexdigest()
    want = meta.get("weights_sha256")
    if want is not None and want != have:
        raise CheckpointError(f"{w_path} is not the file its config.json was saved with (sha256 {have[:12]}…, "
                              f"recorded {str(want)[:12]}…): the weights are corrupt or were replaced; "
                              "restore the checkpoint (reinstall the add-on for the shipped models)")
    try:
        tensors = load_bytes(data)
    except (SafetensorError, OSError, ValueError) as err:
        raise CheckpointError(f"{w_path} cannot be read ({err}); the checkpoint is corrupt") from None
    meta["weights_sha256"] = have
    return meta, tensors


def load_weights(model, tensors: dict[str, torch.Tensor], folder: str | os.PathLike, what: str,
                 derived: tuple[str, ...] = ()) -> None:
    """Load ``tensors`` into ``model`` exactly, or say in one line which entry does not fit.

    ``derived``: buffers the model rebuilds from its config (not saved).
    """
    own = model.state_dict()
    missing = sorted(k for k in own if k not in tensors and k not in derived)
    unexpected = sorted(k for k in tensors if k not in own)
    for key in sorted(set(own) & set(tensors)):
        if tuple(own[key].shape) != tuple(tensors[key].shape):
            raise CheckpointError(f"{folder} does not hold a usable {what}: {key} has shape "
                                  f"{tuple(tensors[key].shape)} in the file but {tuple(own[key].shape)} in the "
                                  "model its config.json describes (the config and the weights disagree)")
    if missing or unexpected:
        parts = ([f"missing {', '.join(missing[:3])}" + (" ..." if len(missing) > 3 else "")] if missing else []) \
            + ([f"unexpected {', '.join(unexpected[:3])}" + (" ..." if len(unexpected) > 3 else "")]
               if unexpected else [])
        raise CheckpointError(f"{folder} does not hold a usable {what}: its weights do not fit the model its "
                              f"config.json describes ({'; '.join(parts)})")
    model.load_state_dict(tensors, strict=False)


def update_config(folder: str | os.PathLike, kind: str, changes: dict[str, Any]) -> None:
    """Rewrite entries of a checkpoint's ``config.json`` atomically (its weights are untouched).

    ``changes`` maps top-level keys to new values; a key ``"config.NAME"`` sets one field of the
    model config.  The folder must hold a readable checkpoint of ``kind``.
    """
    meta, _ = load_checkpoint(folder, kind)  # verified: its weights_sha256 stays what it records
    for key, value in changes.items():
        head, _, field = key.partition(".")
        if field:
            meta[head][field] = value
        else:
            meta[key] = value
    path = os.path.join(os.fspath(folder), CONFIG_FILE)
    fd, tmp = tempfile.mkstemp(prefix=".config-", dir=os.fspath(folder))
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(meta, fh, indent=1)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def training_record(model) -> dict[str, Any]:
    """What the training of a loaded model recorded (``config.json``'s ``"training"``); empty for a
    model built in memory or a checkpoint that records none."""
    return ((getattr(model, "meta", None) or {}).get("training")) or {}


def weights_sha256(folder: str | os.PathLike) -> str:
    """sha256 of a checkpoint's weights file: what models trained on top of it record."""
    import hashlib

    digest = hashlib.sha256()
    with open(os.path.join(os.fspath(folder), WEIGHTS_FILE), "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def config_from_dict(cls, data: dict[str, Any], ignore: tuple[str, ...] = ()):
    """A frozen config dataclass from a dict (JSON lists become tuples); unknown fields are refused.

    ``ignore``: fields older checkpoints carry that the class no longer has (settings that moved
    to the training config); they are dropped.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{cls.__name__} must be a JSON object, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    data = {k: v for k, v in data.items() if k not in ignore}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{cls.__name__} has no field(s) {', '.join(unknown)}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    defaults = cls()
    for key, value in values.items():  # the type of each field is its default's
        want = type(getattr(defaults, key))
        ok = (isinstance(value, bool) if want is bool else
              isinstance(value, int) and not isinstance(value, bool) if want is int else
              isinstance(value, (int, float)) and not isinstance(value, bool) if want is float else
              isinstance(value, want))
        if not ok:
            kind = {bool: "true or false", int: "a whole number", float: "a number", str: "text",
                    tuple: "a list"}.get(want, f"a {want.__name__}")
            raise ConfigError(f"{cls.__name__}.{key} must be {kind}, got {value!r}")
    return cls(**values)


def override(config, assignments: list[str]):
    """Apply ``key=value`` overrides to a frozen config, type-checked against its fields.

    >>> override(EvaluatorConfig(), ["embed_dim=128"])  # doctest: +SKIP
    """
    fields = {f.name: f for f in dataclasses.fields(config)}
    changes = {}
    for item in assignments:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or key not in fields:
            raise ConfigError(f"bad override {item!r}: expected key=value with key one of "
                              f"{', '.join(sorted(fields))}")
        current = getattr(config, key)
        try:
            if isinstance(current, bool):
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError
                value = text.lower() in ("true", "1")
            elif isinstance(current, int):
                value = int(text)
            elif isinstance(current, float):
                value = float(text)
            elif isinstance(current, tuple):
                kind = type(current[0]) if current else int
                value = tuple(kind(v) for v in text.split(",") if v.strip())
            else:
                value = text
        except ValueError:
            raise ConfigError(f"bad override {item!r}: {key} takes a {type(current).__name__}") from None
        changes[key] = value
    return dataclasses.replace(config, **changes)
