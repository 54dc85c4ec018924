"""Checks on a saved model file before SB3 rebuilds a model from it, and how saved files name classes."""

from __future__ import annotations

import contextlib
import importlib
import io
import json
import pathlib
import zipfile
from collections.abc import Iterator, Sequence
from typing import Any

import torch as th
from stable_baselines3.common.save_util import open_path

#: The archive parts SB3's ``load`` needs, and those that mark a copilot and an intent decoder file (not SB3 models).
REQUIRED_ARCHIVE_MEMBERS = ("data", "policy.pth")
COPILOT_CONFIG = "copilot.json"
DECODER_CONFIG = "decoder.json"

_REPAIR = "Save the model again, or use another copy of the file."


def check_model_file(
    path: str | pathlib.Path | io.BufferedIOBase, algorithm: str, marker_keys: Sequence[str], hint: str = ""
) -> None:
    """Check that ``path`` is a complete, undamaged SB3 model archive saved by ``algorithm``.

    :param path: what the user passed to ``load`` (a file object is not checked)
    :param algorithm: the loading class's name, for the messages
    :param marker_keys: keys of the saved ``data`` that its models have and other algorithms' lack
    :param hint: what to do with another algorithm's model (appended to that message)
    :raises FileNotFoundError: when the file does not exist
    :raises ValueError: when it is not a zip, truncated, damaged, not an SB3 model or another algorithm's
    """
    if not isinstance(path, (str, pathlib.Path)):
        return  # a file object: SB3 reads it as it is, and reading it here would move its position
    try:
        file = open_path(path, "r", verbose=0, suffix="zip")  # SB3's own resolution: path, else path.zip
    except FileNotFoundError:
        raise FileNotFoundError(
            f"No model file at {str(path)!r} (nor {str(path)}.zip). "
            "Check the path; models are saved with model.save(path), which writes path.zip."
        ) from None
    shown = str(getattr(file, "name", path))
    try:
        with file, zipfile.ZipFile(file) as archive:
            names = set(archive.namelist())
            missing = [m for m in REQUIRED_ARCHIVE_MEMBERS if m not in names]
            if missing and COPILOT_CONFIG in names:
                raise ValueError(
                    f"{shown!r} is a copilot file (SharedControlPolicy.save), not an SB3 model: load it with "
                    "SharedControlPolicy.load(path); its trained model is then copilot.model."
                )
            if missing and DECODER_CONFIG in names:
                raise ValueError(
                    f"{shown!r} is an intent decoder file (IntentDecoder.save), not an SB3 model: give it as a "
                    "decoder (hrlpc ... --decoder FILE) or load it with IntentDecoder.load(path)."
                )
            if missing:
                raise ValueError(
                    f"{shown!r} is not a complete SB3 model file: it lacks {', '.join(missing)} (a truncated file, "
                    f"or not a model). {_REPAIR}"
                )
            damaged = archive.testzip()  # reads every member and checks its CRC
            if damaged is not None:
                raise ValueError(f"{shown!r} is damaged: its part {damaged!r} fails the CRC check. {_REPAIR}")
            data = json.loads(archive.read("data"))
            for name in sorted(n for n in names if n.endswith(".pth")):
                try:
                    th.load(io.BytesIO(archive.read(name)), map_location="cpu", weights_only=True)
                except Exception as e:  # torch's reader raises RuntimeError, pickle errors, ...
                    first = (str(e).strip().splitlines() or [type(e).__name__])[0]
                    if "weights_only" in first:  # torch's advice to unpickle it anyway is wrong for a damaged file
                        first = "not a network file torch can read without running code from it"
                    raise ValueError(
                        f"{shown!r} is damaged: torch cannot read its part {name!r} ({first}). {_REPAIR}"
                    ) from None
    except zipfile.BadZipFile as e:
        raise ValueError(
            f"{shown!r} is not a readable model file ({e}): it is not a zip archive, or it is truncated. {_REPAIR}"
        ) from None
    except (OSError, EOFError, zipfile.LargeZipFile, NotImplementedError) as e:
        raise ValueError(f"Cannot read the model file {shown!r}: {e}. {_REPAIR}") from None
    except json.JSONDecodeError as e:
        raise ValueError(
            f"{shown!r} is damaged: its saved settings ('data') are not valid JSON ({e}). {_REPAIR}"
        ) from None
    absent = [key for key in marker_keys if key not in data]
    if absent and len(absent) < len(marker_keys):  # a model of this class, saved with save(path, exclude=[...])
        raise ValueError(
            f"{shown!r}: this {algorithm} model was saved without {', '.join(absent)} (save(path, exclude=[...])?), "
            f"which {algorithm} needs to load: save the model again without excluding them."
        )
    if absent:
        raise ValueError(
            f"{shown!r} holds a model of another algorithm, not {algorithm}: its saved settings lack "
            f"{', '.join(absent)}. Load it with the class that saved it{' (' + hint + ')' if hint else ''}."
        )


@contextlib.contextmanager
def explain_missing_module(path: Any) -> Iterator[None]:
    """Turn a ``ModuleNotFoundError`` while SB3 unpickles a model (constraints, pilots, rules) into a ``ValueError``."""
    try:
        yield
    except ModuleNotFoundError as e:
        raise ValueError(
            f"{path} holds constraints, pilots or rules defined in the module {e.name!r}, which cannot be imported "
            "here. Make that module importable (install it, or add its folder to PYTHONPATH) and load again; "
            "functions defined in a script's __main__ load only from a script that defines them too."
        ) from None


def class_path(cls: type) -> str:
    """``"module:qualname"`` of a class, as saved files record it for :func:`import_class`."""
    return f"{cls.__module__}:{cls.__qualname__}"


def import_class(path: str, base: type | None = None) -> type:
    """The class that :func:`class_path` named (``qualname`` may be dotted).

    :param base: when given, the class must be ``base`` or a subclass of it
    :raises ValueError: when ``path`` is malformed, its module or class cannot be found, or it is not a ``base``
    """
    module_name, sep, qualname = path.partition(":")
    if not sep or not module_name or not qualname:
        raise ValueError(f"A saved class name looks like 'package.module:ClassName', got {path!r}.")
    try:
        found: Any = importlib.import_module(module_name)
        for part in qualname.split("."):
            found = getattr(found, part)
    except (ImportError, AttributeError) as e:
        raise ValueError(
            f"Cannot find the class {path!r} the file was saved with ({e}); install the package that defines it, "
            "or load with the version of sb3_hrlpc that saved the file."
        ) from None
    if not isinstance(found, type) or (base is not None and not issubclass(found, base)):
        expected = "a class" if base is None else f"a {base.__name__} class"
        raise ValueError(f"{path!r} names {found!r}, not {expected}.")
    return found
