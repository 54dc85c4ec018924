"""A copilot in a file that is safe to download: JSON configuration and safetensors weights, nothing pickled.

:meth:`SharedControlPolicy.save <sb3_hrlpc.SharedControlPolicy.save>` keeps only what the copilot needs to act
(the assisting member's network, not the ensemble or its buffer). Loading rebuilds every part from registered names
and numbers: nothing is imported from names in the file and nothing is unpickled. Intent decoder files
(:mod:`~sb3_hrlpc.shared_control.decoder_file`) are the same kind of archive (:class:`SafeArchive`).

File format (``sb3_hrlpc.copilot``, version 1)
-----------------------------------------------
A zip archive with two members:

``copilot.json`` (UTF-8 JSON)
    ``format`` (``"sb3_hrlpc.copilot"``), ``format_version`` (1), ``sb3_hrlpc_version``, the copilot's settings
    (``alpha``, ``beta``, ``rule``, ``min_q_range``, ``override_action``, ``cost_memory``, ``trust``,
    ``arbitration_actions``, ``similarity`` as A x A floats), ``member`` (name), ``constraint`` and
    ``arbitration_constraint`` (registry configs, ``{"type": ..., ...}``), ``decoder`` (``class``,
    ``format_version``, ``config``, ``weights``; pilot models by name, tensors by key), ``observation_space``
    (``low``, ``high``, ``shape``, ``dtype``), ``action_space`` (``n``) and ``network`` (``sizes``: input,
    hidden..., ``activation``, ``n_quantiles``, ``n_actions``, ``dueling``).
``weights.safetensors``
    The tensors: ``q.hidden.<i>.weight`` ``(in, out)``, ``q.hidden.<i>.bias`` ``(out,)``, ``q.head.weight``,
    ``q.head.bias`` (and ``q.value_head.*`` for a dueling net), then the decoder's tensors under ``decoder.``.

The member's network computes ``h = act(h @ W_i + b_i)`` for each hidden layer, then
``quantiles = (h @ W_head + b_head).view(B, n_quantiles, n_actions)`` (dueling: ``V + A - mean_a A``); its
Q-values are the mean over quantiles.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import zipfile
from typing import Any, BinaryIO

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_hrlpc.common.loading import COPILOT_CONFIG, DECODER_CONFIG
from sb3_hrlpc.constraints.base import PolicyConstraint

FORMAT = "sb3_hrlpc.copilot"
FORMAT_VERSION = 1
CONFIG_NAME = COPILOT_CONFIG  # the one definition is where SB3 model files are checked
WEIGHTS_NAME = "weights.safetensors"
#: Refuse archive members larger than this (a copilot is a few MB).
MAX_MEMBER_BYTES = 256 * 1024 * 1024


class CopilotFileError(ValueError):
    """A file that is not a readable copilot: missing parts, corrupt, foreign or unsafe (pickled)."""


def _pilot_by_name(name: str) -> Any:
    """A fresh pilot of the populations called ``name``, or ``None``."""
    from sb3_hrlpc.pilots.populations import make_pilot

    try:
        return make_pilot(name)
    except KeyError:
        return None


def _same_knowledge(a: Any, b: Any) -> bool:
    """Whether two pilots intend the same actions on a fixed probe of states."""
    probe = np.random.default_rng(0).uniform(-1.0, 1.0, size=(256, 9))
    probe[:, 6:8] = probe[:, 6:8] > 0.5
    return bool(np.array_equal(np.asarray(a.intended_action(probe)), np.asarray(b.intended_action(probe))))


def _encode(value: Any, tensors: dict[str, th.Tensor], where: str) -> Any:
    """A decoder config value as JSON; tensors go to ``tensors``, pilot models become their names."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, (list, tuple)):
        return [_encode(v, tensors, f"{where}.{i}") for i, v in enumerate(value)]
    if isinstance(value, dict):
        return {str(k): _encode(v, tensors, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, th.Tensor):
        tensors[where] = value.detach().cpu().contiguous()
        return {"__tensor__": where}
    if isinstance(value, np.ndarray):
        tensors[where] = th.as_tensor(value).contiguous()
        return {"__ndarray__": where}
    if callable(getattr(value, "intended_action", None)) and isinstance(getattr(value, "name", None), str):
        rebuilt = _pilot_by_name(value.name)
        if rebuilt is not None and _same_knowledge(value, rebuilt):
            return {"__pilot__": value.name}
        from sb3_hrlpc.pilots.heuristic import HeuristicPilot

        if type(value) is HeuristicPilot:  # a plain expert with its own gains: saved by its parameters
            return {"__heuristic_pilot__": {"name": value.name, **value.gains}}
        raise CopilotFileError(
            f"The decoder's pilot model {value.name!r} cannot be saved by name: no pilot of "
            "sb3_hrlpc.pilots.populations has that name and the same intended actions. Use pilots of "
            "pilot_population()/volunteer_population() or plain HeuristicPilots as the decoder's models."
        )
    raise CopilotFileError(f"The decoder's {where} = {value!r} cannot be saved without pickle.")


def _decode(value: Any, tensors: dict[str, th.Tensor]) -> Any:
    if isinstance(value, list):
        return [_decode(v, tensors) for v in value]
    if isinstance(value, dict):
        if set(value) == {"__tensor__"}:
            return tensors[_tensor_key(value["__tensor__"], tensors)]
        if set(value) == {"__ndarray__"}:
            return tensors[_tensor_key(value["__ndarray__"], tensors)].numpy()
        if set(value) == {"__heuristic_pilot__"}:
            from sb3_hrlpc.pilots.heuristic import HeuristicPilot

            try:
                return HeuristicPilot(**value["__heuristic_pilot__"])
            except (TypeError, ValueError) as e:
                raise CopilotFileError(f"The decoder's expert pilot model has bad parameters ({e}).") from e
        if set(value) == {"__pilot__"}:
            pilot = _pilot_by_name(str(value["__pilot__"]))
            if pilot is None:
                raise CopilotFileError(f"The decoder names an unknown pilot model {value['__pilot__']!r}.")
            return pilot
        return {k: _decode(v, tensors) for k, v in value.items()}
    return value


def _tensor_key(key: Any, tensors: dict[str, th.Tensor]) -> str:
    if key not in tensors:
        raise CopilotFileError(f"The configuration refers to a tensor {key!r} that the weights do not hold.")
    return key


def decoder_to_json(decoder: Any, tensors: dict[str, th.Tensor]) -> dict[str, Any]:
    """The intent decoder's ``to_dict()`` as JSON; its tensors are added to ``tensors`` under ``decoder.``."""
    from sb3_hrlpc.shared_control.intent import IntentDecoder

    if not isinstance(decoder, IntentDecoder):
        raise CopilotFileError(
            f"The intent decoder {decoder!r} is not an sb3_hrlpc IntentDecoder, so it cannot be saved without "
            "pickle. Subclass sb3_hrlpc.shared_control.intent.IntentDecoder, or save the copilot with a built-in "
            "decoder and pass intent=... to SharedControlPolicy.load."
        )
    data = decoder.to_dict()
    head = {"class": data["class"], "format_version": data.get("format_version", 1)}
    config = _encode(data["config"], tensors, "decoder.config")
    return {**head, "config": config, "weights": _encode(dict(data.get("weights", {})), tensors, "decoder.weights")}


def decoder_from_json(data: dict[str, Any], tensors: dict[str, th.Tensor], base: type | None = None) -> Any:
    """Rebuild the intent decoder saved by :func:`decoder_to_json` from ``tensors`` (its class from the registry).

    :param base: the decoder must be of this class or a subclass (``TypeError`` otherwise); ``None``: any decoder
    """
    from sb3_hrlpc.shared_control.intent import IntentDecoder

    saved = {"class": data["class"], "format_version": data["format_version"]}
    saved |= {"config": _decode(data["config"], tensors), "weights": _decode(data["weights"], tensors)}
    return (base or IntentDecoder).from_dict(saved)


def constraint_to_json(constraint: PolicyConstraint) -> dict[str, Any]:
    """The constraint's registry config (``get_config()``), checked to be plain JSON."""
    try:
        config = constraint.get_config()
        json.dumps(config)
    except (NotImplementedError, ValueError, TypeError) as e:
        raise CopilotFileError(f"The member's constraint '{constraint.name}' cannot be saved: {e}") from e
    return config


def constraint_from_json(config: dict[str, Any]) -> PolicyConstraint:
    """Rebuild a constraint from its registry config (only registered types; rules by registered name)."""
    from sb3_hrlpc.constraints import constraint_from_config

    try:
        return constraint_from_config(config)
    except KeyError as e:
        raise CopilotFileError(f"The copilot's constraint cannot be rebuilt: {e.args[0] if e.args else e}") from e


@dataclasses.dataclass(frozen=True)
class SafeArchive:
    """One kind of safe file: a zip of a JSON configuration (``config_name``) and ``weights.safetensors``.

    :param format: the configuration's ``format`` entry (``"sb3_hrlpc.copilot"``)
    :param format_version: the newest version of that format this sb3_hrlpc writes and reads
    :param config_name: the archive member holding the JSON configuration
    :param what: the kind of file, ``suffix`` its conventional suffix, ``save_with`` what writes it (for messages)
    :param error: the exception raised for a file that cannot be read
    """

    format: str
    format_version: int
    config_name: str
    what: str
    suffix: str
    save_with: str
    error: type[ValueError]

    @property
    def a_what(self) -> str:
        """:attr:`what` with its article (``"a copilot file"``, ``"an intent decoder file"``)."""
        return f"{'an' if self.what[:1] in 'aeiou' else 'a'} {self.what}"


#: The copilot file.
COPILOT = SafeArchive(
    FORMAT, FORMAT_VERSION, CONFIG_NAME, "copilot file", ".zip", "SharedControlPolicy.save()", CopilotFileError
)

#: What other safe or SB3 archives hold, to say what a file given in the wrong place is.
_FOREIGN_ARCHIVES = {
    COPILOT_CONFIG: "it is a copilot file: load it with SharedControlPolicy.load",
    DECODER_CONFIG: "it is an intent decoder file: load it with IntentDecoder.load",
    "data": "it looks like an SB3 model: load it with HRLPC.load",
}


def _shown(source: str | os.PathLike | BinaryIO) -> str:
    return str(source) if isinstance(source, (str, os.PathLike)) else str(getattr(source, "name", "the file given"))


def write_archive(
    target: str | os.PathLike | BinaryIO, kind: SafeArchive, config: dict[str, Any], tensors: dict[str, th.Tensor]
) -> pathlib.Path | None:
    """Write ``config`` (plain JSON values, with ``kind``'s format header) and ``tensors`` as a ``kind`` archive.

    :param target: a path (written atomically: a temporary file is renamed once complete) or a binary file object
    :return: the path written, or ``None`` for a file object
    :raises IsADirectoryError: when the path is a folder (or becomes one while the file is written)
    """
    from safetensors.torch import save

    def write(destination: str | os.PathLike | BinaryIO) -> None:
        with zipfile.ZipFile(destination, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            header = {"format": kind.format, "format_version": kind.format_version}
            archive.writestr(kind.config_name, json.dumps({**header, **config}))
            archive.writestr(WEIGHTS_NAME, save({k: v.detach().cpu().contiguous() for k, v in tensors.items()}))

    if not isinstance(target, (str, os.PathLike)):
        write(target)
        return None
    path = pathlib.Path(target)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder; give the {kind.what}'s path, for example {path / 'name.zip'}.")
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(path.name + ".partial")
    try:  # whatever fails, no temporary file is left behind
        write(temporary)
        os.replace(temporary, path)
    except BaseException as error:
        if temporary.is_file():
            temporary.unlink()
        if isinstance(error, OSError) and path.is_dir():  # made a folder while the file was written
            raise IsADirectoryError(f"{path} is a folder; give the {kind.what}'s path.") from error
        raise
    return path


def write_copilot(path: str | os.PathLike, config: dict[str, Any], tensors: dict[str, th.Tensor]) -> pathlib.Path:
    """:func:`write_archive` of a copilot file at ``path``."""
    written = write_archive(path, COPILOT, config, tensors)
    assert written is not None
    return written


def _describe_foreign(shown: str, head: bytes, kind: SafeArchive) -> str:
    if head[:1] == b"\x80":  # the PROTO opcode that starts every pickle of protocol 2 or later
        return (
            f"{shown} is a Python pickle, not {kind.a_what}. Unpickling can run any code, so sb3_hrlpc refuses to "
            f"load it (files saved by sb3_hrlpc before the safe format were pickles: save them again with "
            f"{kind.save_with} from a trusted installation)."
        )
    return (
        f"{shown} is not {kind.a_what}: not a zip archive (truncated, corrupt or another kind of file). Save one "
        f"with {kind.save_with}."
    )


def read_archive(
    source: str | os.PathLike | BinaryIO, kind: SafeArchive
) -> tuple[dict[str, Any], dict[str, th.Tensor]]:
    """Read a ``kind`` archive's JSON configuration and tensors (nothing unpickled or imported).

    :param source: a path or a binary file object (read from its current position)
    :raises FileNotFoundError: when ``source`` is a path that does not exist
    :raises ValueError: (``kind.error``) for a directory, a pickle, not a zip, another kind of file, or a missing or
        corrupt part
    """
    from safetensors.torch import load

    shown = _shown(source)
    if isinstance(source, (str, os.PathLike)):
        source = pathlib.Path(source)
        if not source.exists():
            raise FileNotFoundError(f"No {kind.what} {shown}.")
        if source.is_dir():
            raise kind.error(f"{shown} is a directory; give the path of {kind.a_what} ({kind.suffix}).")
        with open(source, "rb") as file:
            head = file.read(64)
    else:
        start = source.tell()
        head = source.read(64)
        source.seek(start)
    if not zipfile.is_zipfile(source):
        raise kind.error(_describe_foreign(shown, head, kind))
    try:
        with zipfile.ZipFile(source) as archive:
            names = set(archive.namelist())
            missing = {kind.config_name, WEIGHTS_NAME} - names
            if missing:
                hints = [hint for member, hint in _FOREIGN_ARCHIVES.items() if member in names]
                hint = f" ({hints[0]})" if hints else ""
                raise kind.error(f"{shown} is not {kind.a_what}: it lacks {sorted(missing)}{hint}.")
            for name in (kind.config_name, WEIGHTS_NAME):
                if archive.getinfo(name).file_size > MAX_MEMBER_BYTES:
                    raise kind.error(f"{shown} has a part {name} larger than {MAX_MEMBER_BYTES} bytes; refused.")
            config = json.loads(archive.read(kind.config_name).decode("utf-8"))
            tensors = load(archive.read(WEIGHTS_NAME))
    except kind.error:
        raise
    except Exception as e:  # a damaged zip, bad JSON, bad safetensors header
        raise kind.error(
            f"{shown} is a damaged {kind.what} ({type(e).__name__}: {e}); download or save it again."
        ) from e
    if not isinstance(config, dict) or config.get("format") != kind.format:
        raise kind.error(f"{shown} is not {kind.a_what} (its {kind.config_name} has no format {kind.format!r}).")
    version = config.get("format_version", 0)
    if not isinstance(version, int) or version > kind.format_version:
        raise kind.error(
            f"{shown} has {kind.what} format version {version!r}, newer than this sb3_hrlpc reads "
            f"({kind.format_version}); upgrade sb3_hrlpc."
        )
    return config, tensors


def read_copilot(path: str | os.PathLike) -> tuple[dict[str, Any], dict[str, th.Tensor]]:
    """:func:`read_archive` of a copilot file (raises ``CopilotFileError``)."""
    return read_archive(path, COPILOT)


def is_copilot_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a zip holding ``copilot.json`` (a copilot, not an SB3 model)."""
    try:
        with zipfile.ZipFile(path) as archive:
            return CONFIG_NAME in archive.namelist()
    except (OSError, zipfile.BadZipFile):
        return False


def space_to_json(space: spaces.Box) -> dict[str, Any]:
    """A Box space as plain numbers."""
    return {
        "low": space.low.tolist(),
        "high": space.high.tolist(),
        "shape": list(space.shape),
        "dtype": str(space.dtype),
    }


def space_from_json(data: dict[str, Any]) -> spaces.Box:
    """The inverse of :func:`space_to_json`."""
    dtype = np.dtype(data.get("dtype", "float32"))
    if dtype.kind != "f":
        raise CopilotFileError(f"Unsupported observation dtype {dtype} in a copilot file.")
    return spaces.Box(np.asarray(data["low"], dtype), np.asarray(data["high"], dtype), tuple(data["shape"]), dtype)


__all__ = [
    "COPILOT",
    "CopilotFileError",
    "SafeArchive",
    "is_copilot_file",
    "read_archive",
    "read_copilot",
    "write_archive",
    "write_copilot",
]
