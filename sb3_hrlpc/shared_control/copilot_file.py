"""A copilot in a file that is safe to download: JSON configuration and safetensors weights, nothing pickled.

:meth:`SharedControlPolicy.save <sb3_hrlpc.SharedControlPolicy.save>` keeps only what the copilot needs to act:
the assisting member's quantile network (not the HRLPC ensemble, its target network or its replay buffer), its
policy constraint, the intent decoder, ``alpha``, ``beta``, the arbitration rule and the similarity ``rho``.
Loading rebuilds every part from registered names and parameters; no code is imported from names inside the file
and nothing is unpickled, so a crafted file cannot run anything.

File format (``sb3_hrlpc.copilot``, version 1)
-----------------------------------------------
A zip archive with two members:

``copilot.json`` (UTF-8 JSON)
    ``format`` (``"sb3_hrlpc.copilot"``), ``format_version`` (1), ``sb3_hrlpc_version``, ``alpha``, ``beta``,
    ``rule`` (``"hrlpc"`` or ``"reddy"``), ``member`` (the assisting member's name), ``constraint`` (the member's
    constraint as its registry config, ``{"type": ..., ...}``), ``arbitration_actions`` and
    ``arbitration_constraint`` (what the ``Omega`` sets run over, as a registry config), ``decoder`` (``class``,
    ``format_version`` and ``config`` of the intent decoder; pilot models are given by name, tensors by their key in
    the weights),
    ``similarity`` (A x A list of floats), ``observation_space`` (``low``, ``high``, ``shape``, ``dtype``),
    ``action_space`` (``n``) and ``network`` (``sizes``: input, hidden..., ``activation``, ``n_quantiles``,
    ``n_actions``, ``dueling``).
``weights.safetensors``
    The tensors: ``q.hidden.<i>.weight`` ``(in, out)``, ``q.hidden.<i>.bias`` ``(out,)``, ``q.head.weight``,
    ``q.head.bias`` (and ``q.value_head.*`` for a dueling net), then the decoder's tensors under ``decoder.``.

The member's network computes ``h = act(h @ W_i + b_i)`` for each hidden layer, then
``quantiles = (h @ W_head + b_head).view(B, n_quantiles, n_actions)`` (dueling: ``V + A - mean_a A``); its
Q-values are the mean over quantiles.
"""

from __future__ import annotations

import json
import os
import pathlib
import zipfile
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_hrlpc.common.loading import COPILOT_CONFIG
from sb3_hrlpc.constraints.base import PolicyConstraint

FORMAT = "sb3_hrlpc.copilot"
FORMAT_VERSION = 1
CONFIG_NAME = COPILOT_CONFIG  # the one definition is where SB3 model files are checked
WEIGHTS_NAME = "weights.safetensors"
#: Refuse archive members larger than this (a copilot is a few MB).
MAX_MEMBER_BYTES = 256 * 1024 * 1024


class CopilotFileError(ValueError):
    """A file that is not a readable copilot: missing parts, corrupt, foreign or unsafe (pickled)."""


# ====================================================================== decoder and constraint configs
def _pilot_by_name(name: str) -> Any:
    """A fresh pilot of the named populations called ``name``, or ``None``."""
    from sb3_hrlpc.pilots.populations import make_pilot

    try:
        return make_pilot(name)
    except KeyError:
        return None


def _same_knowledge(a: Any, b: Any) -> bool:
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
    return {
        "class": data["class"],
        "format_version": data.get("format_version", 1),
        "config": _encode(data["config"], tensors, "decoder.config"),
        "weights": _encode(dict(data.get("weights", {})), tensors, "decoder.weights"),
    }


def decoder_from_json(data: dict[str, Any], tensors: dict[str, th.Tensor]) -> Any:
    """Rebuild the intent decoder saved by :func:`decoder_to_json` (its class from the decoders' registry)."""
    from sb3_hrlpc.shared_control.intent import IntentDecoder

    return IntentDecoder.from_dict(
        {
            "class": data["class"],
            "format_version": data["format_version"],
            "config": _decode(data["config"], tensors),
            "weights": _decode(data["weights"], tensors),
        }
    )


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


# ====================================================================== the archive
def write_copilot(path: str | os.PathLike, config: dict[str, Any], tensors: dict[str, th.Tensor]) -> pathlib.Path:
    """Write ``copilot.json`` and ``weights.safetensors`` into a zip at ``path`` (atomically: a temporary file is
    renamed once complete; whatever fails, no temporary file is left behind).

    :raises IsADirectoryError: when ``path`` is a folder (or becomes one while the file is written)
    """
    from safetensors.torch import save

    path = pathlib.Path(path)
    if path.is_dir():
        example = path / "copilot.zip"
        raise IsADirectoryError(f"{path} is a folder; give the copilot file's path, for example {example}.")
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(path.name + ".partial")
    try:
        with zipfile.ZipFile(temporary, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            archive.writestr(CONFIG_NAME, json.dumps({"format": FORMAT, "format_version": FORMAT_VERSION, **config}))
            archive.writestr(WEIGHTS_NAME, save({k: v.detach().cpu().contiguous() for k, v in tensors.items()}))
        os.replace(temporary, path)
    except BaseException as error:
        if temporary.is_file():
            temporary.unlink()
        if isinstance(error, OSError) and path.is_dir():  # made a folder while the file was written
            raise IsADirectoryError(f"{path} is a folder; give the copilot file's path.") from error
        raise
    return path


def _describe_foreign(path: pathlib.Path, head: bytes) -> str:
    if head[:1] == b"\x80":  # the PROTO opcode that starts every pickle of protocol 2 or later
        return (
            f"{path} is a Python pickle, not a copilot file. Unpickling can run any code, so sb3_hrlpc refuses to "
            "load it (copilots saved by sb3_hrlpc before the safe format were pickles: save them again with "
            "SharedControlPolicy.save from a trusted session)."
        )
    return (
        f"{path} is not a copilot file: not a zip archive (truncated, corrupt or another kind of file). Save one "
        "with SharedControlPolicy.save()."
    )


def read_copilot(path: str | os.PathLike) -> tuple[dict[str, Any], dict[str, th.Tensor]]:
    """Read a copilot archive: its JSON configuration and its tensors. Nothing is unpickled or imported.

    :raises FileNotFoundError: when ``path`` does not exist
    :raises CopilotFileError: when it is a directory, a pickle, not a zip, or lacks or corrupts a part
    """
    from safetensors.torch import load

    path = pathlib.Path(path)
    if not path.exists():
        raise FileNotFoundError(f"No copilot file {path}.")
    if path.is_dir():
        raise CopilotFileError(f"{path} is a directory; give the path of a copilot file (.zip).")
    with open(path, "rb") as file:
        head = file.read(64)
    if not zipfile.is_zipfile(path):
        raise CopilotFileError(_describe_foreign(path, head))
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
            missing = {CONFIG_NAME, WEIGHTS_NAME} - names
            if missing:
                hint = " (it looks like an SB3 model: load it with HRLPC.load)" if "data" in names else ""
                raise CopilotFileError(f"{path} is not a copilot file: it lacks {sorted(missing)}{hint}.")
            for name in (CONFIG_NAME, WEIGHTS_NAME):
                if archive.getinfo(name).file_size > MAX_MEMBER_BYTES:
                    raise CopilotFileError(f"{path}: {name} is larger than {MAX_MEMBER_BYTES} bytes; refused.")
            config = json.loads(archive.read(CONFIG_NAME).decode("utf-8"))
            tensors = load(archive.read(WEIGHTS_NAME))
    except CopilotFileError:
        raise
    except Exception as e:  # a damaged zip, bad JSON, bad safetensors header
        raise CopilotFileError(
            f"{path} is a damaged copilot file ({type(e).__name__}: {e}); download or save it again."
        ) from e
    if not isinstance(config, dict) or config.get("format") != FORMAT:
        raise CopilotFileError(f"{path} is not a copilot file (its {CONFIG_NAME} has no format {FORMAT!r}).")
    if int(config.get("format_version", 0)) > FORMAT_VERSION:
        raise CopilotFileError(
            f"{path} has copilot format version {config['format_version']}, newer than this sb3_hrlpc reads "
            f"({FORMAT_VERSION}); upgrade sb3_hrlpc."
        )
    return config, tensors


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
    "CopilotFileError",
    "is_copilot_file",
    "read_copilot",
    "write_copilot",
]
