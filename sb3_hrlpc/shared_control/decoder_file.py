"""An intent decoder in a file that is safe to download: JSON configuration and safetensors weights, nothing pickled.

:meth:`IntentDecoder.save <sb3_hrlpc.shared_control.intent.IntentDecoder.save>` writes this format and
:meth:`IntentDecoder.load <sb3_hrlpc.shared_control.intent.IntentDecoder.load>` reads it; the class is looked up in
the decoders' registry (nothing imported from the file, nothing unpickled). Conventional suffix: :data:`SUFFIX`.

File format (``sb3_hrlpc.intent_decoder``, version 1)
-----------------------------------------------------
A zip archive with two members, like a copilot file (:mod:`~sb3_hrlpc.shared_control.copilot_file`):

``decoder.json`` (UTF-8 JSON)
    ``format`` (``"sb3_hrlpc.intent_decoder"``), ``format_version`` (1), ``sb3_hrlpc_version`` and ``decoder``,
    exactly as a copilot file stores its decoder.
``weights.safetensors``
    The decoder's tensors, under ``decoder.``.

Older decoder files are torch pickles: read with ``torch.load(weights_only=True)`` when that can (with a
``FutureWarning`` to save it again), refused otherwise (the Bayesian decoders' pilot models).
"""

from __future__ import annotations

import os
import warnings
import zipfile
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, BinaryIO

import torch as th

from sb3_hrlpc.common.loading import DECODER_CONFIG
from sb3_hrlpc.shared_control.copilot_file import (
    CopilotFileError,
    SafeArchive,
    _shown,
    decoder_from_json,
    decoder_to_json,
    read_archive,
    write_archive,
)

if TYPE_CHECKING:
    from sb3_hrlpc.shared_control.intent.base import IntentDecoder

FORMAT = "sb3_hrlpc.intent_decoder"
FORMAT_VERSION = 1
#: The conventional suffix of a decoder file (``me.decoder.zip``).
SUFFIX = ".decoder.zip"
#: The oldest torch whose ``weights_only=True`` loading runs no code from a crafted file (CVE-2025-32434).
SAFE_TORCH = (2, 6)


class DecoderFileError(ValueError):
    """A file that is not a readable intent decoder: missing parts, corrupt, foreign or unsafe (pickled)."""


#: The intent decoder file.
DECODER = SafeArchive(
    FORMAT, FORMAT_VERSION, DECODER_CONFIG, "intent decoder file", SUFFIX, "decoder.save()", DecoderFileError
)

_RESAVE = f"decoder.save('name{SUFFIX}')"


def save_decoder(decoder: IntentDecoder, target: str | os.PathLike | BinaryIO) -> None:
    """Write ``decoder`` to ``target`` (a path, written atomically under exactly that name, or a binary file).

    :raises DecoderFileError: when a part cannot be saved without pickle (pilot models that are not named pilots of
        the populations or plain ``HeuristicPilot``)
    """
    from sb3_hrlpc.version import __version__

    tensors: dict[str, th.Tensor] = {}
    try:
        config = {"sb3_hrlpc_version": __version__, "decoder": decoder_to_json(decoder, tensors)}
    except CopilotFileError as e:
        raise DecoderFileError(str(e)) from None
    write_archive(target, DECODER, config, tensors)


def load_decoder(
    source: str | os.PathLike | BinaryIO, base: type[IntentDecoder] | None = None, device: str | th.device = "cpu"
) -> IntentDecoder:
    """Read a decoder written by :func:`save_decoder` (or, safely, an old torch-pickled one).

    :param source: a path or a binary file object
    :param base: the decoder must be of this class or a subclass; ``None``: any ``IntentDecoder``
    :param device: where the tensors of an old (torch) file are mapped
    :raises FileNotFoundError: when ``source`` is a path that does not exist
    :raises DecoderFileError: (a ``ValueError``) for a file that is not a decoder file, is damaged, names an
        unregistered class, or is a pickle that cannot be read safely
    :raises TypeError: when it holds a decoder that is not a ``base``
    """
    from sb3_hrlpc.shared_control.intent.base import IntentDecoder  # intent.base saves and loads through this module

    base = IntentDecoder if base is None else base
    shown = _shown(source)
    if _is_torch_file(source):
        return _load_torch_file(source, shown, base, device)
    config, tensors = read_archive(source, DECODER)
    data = config.get("decoder")
    _check_class(data, shown, base)
    try:
        return decoder_from_json(data, tensors, base)
    except CopilotFileError as e:
        raise DecoderFileError(f"{shown} holds a decoder that cannot be rebuilt: {e}") from None
    except (KeyError, TypeError, ValueError) as e:
        raise DecoderFileError(
            f"{shown} is a damaged intent decoder file: its configuration is incomplete or wrong "
            f"({type(e).__name__}: {e}); save it again with {_RESAVE}."
        ) from None


def _check_class(data: Any, shown: str, base: type[IntentDecoder]) -> None:
    """Refuse a saved decoder whose class is not a registered ``base``, before anything is built."""
    from sb3_hrlpc.shared_control.intent.base import IntentDecoder, UnknownDecoderClassError

    name = data.get("class") if isinstance(data, Mapping) else None
    if not isinstance(name, str):
        raise DecoderFileError(f"{shown} is a damaged intent decoder file: it names no decoder class.")
    if name not in IntentDecoder._registry:
        known = sorted(IntentDecoder._registry)
        raise DecoderFileError(
            f"{shown} names a class no decoder is registered as. {UnknownDecoderClassError(name, known)}"
        )
    if not issubclass(IntentDecoder._registry[name], base):
        raise TypeError(f"{shown} holds a {name}, not a {base.__name__}; load it with IntentDecoder.load.")


def _is_torch_file(source: str | os.PathLike | BinaryIO) -> bool:
    """Whether ``source`` is what ``torch.save`` writes (a zip holding ``<name>/data.pkl``, or a bare pickle)."""
    if isinstance(source, (str, os.PathLike)):
        if not os.path.isfile(source):
            return False
        with open(source, "rb") as file:
            return _is_torch_file(file)
    start = source.tell()
    try:
        if source.read(1) == b"\x80":  # the PROTO opcode that starts a pickle (torch's format before its zip files)
            return True
        source.seek(start)
        try:
            if not zipfile.is_zipfile(source):
                return False
            source.seek(start)
            with zipfile.ZipFile(source) as archive:
                return any(name.endswith("/data.pkl") for name in archive.namelist())
        except (OSError, zipfile.BadZipFile):
            return False
    finally:
        source.seek(start)


def _load_torch_file(
    source: str | os.PathLike | BinaryIO, shown: str, base: type[IntentDecoder], device: str | th.device
) -> IntentDecoder:
    version = tuple(int(part) for part in th.__version__.split("+")[0].split(".")[:2] if part.isdigit())
    if version < SAFE_TORCH:
        raise DecoderFileError(
            f"{shown} is an intent decoder file of the old format (a torch pickle), which this torch "
            f"({th.__version__}) cannot read safely; upgrade torch to 2.6 or later to read it, then save it again "
            f"with {_RESAVE}."
        )
    try:
        with warnings.catch_warnings():  # torch's notes on what it met add nothing to the error below
            warnings.simplefilter("ignore")
            data = th.load(source, map_location=device, weights_only=True)
    except Exception:  # torch's restricted unpickler met something other than tensors and plain values
        raise DecoderFileError(
            f"{shown} is a pickle that torch's safe loader cannot read (an old-format Bayesian decoder, or not a "
            "decoder at all), and a full unpickle could run any code: sb3_hrlpc refuses it. Rebuild the decoder in "
            f"code and save it with {_RESAVE}, or, only if you trust the file, unpickle it yourself with torch.load "
            "and pass the dict to IntentDecoder.from_dict."
        ) from None
    if not isinstance(data, Mapping) or "class" not in data:
        raise DecoderFileError(f"{shown} is a torch file but not a saved intent decoder (it has no 'class' entry).")
    _check_class(data, shown, base)
    try:
        decoder = base.from_dict(data)
    except (KeyError, TypeError, ValueError) as e:
        raise DecoderFileError(
            f"{shown} is a damaged old-format intent decoder file ({type(e).__name__}: {e})."
        ) from None
    warnings.warn(
        f"{shown} is an intent decoder file of the old format (a torch pickle, read with torch's safe loader); "
        f"save it again in the safe format: IntentDecoder.load(old).save('name{SUFFIX}').",
        FutureWarning,
        stacklevel=4,  # IntentDecoder.load's caller
    )
    return decoder


__all__ = ["DECODER", "FORMAT", "FORMAT_VERSION", "SUFFIX", "DecoderFileError", "load_decoder", "save_decoder"]
