"""Checks on a saved model file before SB3 rebuilds a model from it.

SB3's ``load`` reports a damaged file with the error of whichever library tripped over it (``zipfile``, torch's
``PytorchStreamReader``) and a file of another algorithm with an error from deep inside the model's constructor.
:func:`check_model_file` looks at the archive first and raises one :class:`ValueError` that says what is wrong with
the file and what to do.
"""

from __future__ import annotations

import io
import json
import pathlib
import zipfile
from collections.abc import Sequence

import torch as th

#: Members of the zip archive that SB3's ``save`` writes and ``load`` needs.
REQUIRED_ARCHIVE_MEMBERS = ("data", "policy.pth")

_REPAIR = "Save the model again, or use another copy of the file."


def resolve_model_path(path: str | pathlib.Path | io.BufferedIOBase) -> pathlib.Path | None:
    """The file SB3's ``load`` would open: ``path`` itself, else ``path`` with ``.zip`` appended.

    :param path: what the user passed to ``load``
    :return: the file's path, or ``None`` for a file object (which SB3 reads as it is)
    :raises FileNotFoundError: when neither file exists
    """
    if not isinstance(path, (str, pathlib.Path)):
        return None
    path = pathlib.Path(path).expanduser()
    if path.is_file():
        return path
    with_suffix = path.with_name(path.name + ".zip")
    if path.suffix != ".zip" and with_suffix.is_file():
        return with_suffix
    raise FileNotFoundError(
        f"No model file at {str(path)!r}" + ("" if path.suffix == ".zip" else f" (nor {str(with_suffix)!r})") + ". "
        "Check the path; models are saved with model.save(path), which writes path.zip."
    )


def check_model_file(
    path: str | pathlib.Path | io.BufferedIOBase, algorithm: str, marker_keys: Sequence[str], hint: str = ""
) -> None:
    """Check that ``path`` is a complete, undamaged SB3 model archive saved by ``algorithm``.

    :param path: what the user passed to ``load`` (a file object is not checked)
    :param algorithm: the class that is loading, for the messages (``"HRLPC"``)
    :param marker_keys: keys of the saved ``data`` that every model of that class has and other algorithms lack
    :param hint: what to do with a model of another algorithm (appended to that message)
    :raises FileNotFoundError: when the file does not exist
    :raises ValueError: when the file is not a zip archive, is truncated or damaged (a CRC check fails, torch
        cannot read a saved network), lacks a part of an SB3 model, or holds a model of another algorithm
    """
    file = resolve_model_path(path)
    if file is None:
        return
    shown = str(file)
    try:
        with zipfile.ZipFile(file) as archive:
            names = set(archive.namelist())
            missing = [m for m in REQUIRED_ARCHIVE_MEMBERS if m not in names]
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
    if absent:
        raise ValueError(
            f"{shown!r} holds a model of another algorithm, not {algorithm}: its saved settings lack "
            f"{', '.join(absent)}. Load it with the class that saved it{' (' + hint + ')' if hint else ''}."
        )
