"""The options that build a copilot (``--model``, ``--alpha``, ``--beta``, ``--decoder``, ``--trust``, ...), shared by
``hrlpc evaluate``, ``tune`` and ``play``, and the copilot they build: a
:class:`~sb3_hrlpc.shared_control.config.CopilotConfig` read from the copilot file (or the defaults for a trained
model) with the options given applied."""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import re
from typing import Any

from sb3_hrlpc.cli.common import (
    MODEL_FILE,
    CommandError,
    cost_memory,
    first_line,
    fraction,
    non_negative_float,
    patience,
    trust_beta,
)

#: An option not given (``None`` is a value of its own for ``--cost-memory`` and the trust's options).
UNSET = object()
#: The destinations of the options that build the copilot (:func:`add_copilot_options`).
COPILOT_OPTION_DESTS = (
    *("model", "alpha", "beta", "min_q_range", "override_action", "cost_memory", "decoder", "member"),
    *("trust", "trust_patience", "trust_probation", "trust_cost_memory", "trust_relax_budget", "remember_pilots"),
)


def add_copilot_options(p: argparse.ArgumentParser, required: bool, thresholds: bool = True) -> None:
    """The options that build the copilot: its model, decoder and member, the arbitration's options and trust,
    and with ``thresholds`` alpha and beta (``hrlpc tune`` searches those itself)."""
    p.add_argument(
        "--model",
        required=required,
        help="an HRLPC model (.zip, from hrlpc train) or a copilot file (SharedControlPolicy.save)"
        + ("" if required else "; default: the copilot shipped with the package"),
    )
    if thresholds:
        p.add_argument(
            "--alpha",
            type=fraction,
            help="alpha in [0, 1], the tolerance for suboptimal human "
            "actions (default: the copilot's saved value, 0.6 for a .zip)",
        )
        p.add_argument(
            "--beta",
            type=fraction,
            help="beta in [0, 1], the tolerance for dangerous human actions "
            "(default: the copilot's saved value, 0.6 for a .zip)",
        )
    # the arbitration's options and the trust: every command that builds a copilot
    p.add_argument(
        "--min-q-range",
        type=non_negative_float,
        help="the arbitration's Q-range floor m in return units: a human action costing at most "
        "(1 - beta) m is kept (default: the copilot's saved value, 0 = the paper's rule for a .zip)",
    )
    p.add_argument(
        "--override-action",
        choices=["best", "member"],
        help="what is executed when the human is overridden: best (the paper's a*) or member (the assisting "
        "member's own greedy action over its constraint) (default: the copilot's saved value, member for a .zip, "
        "measured best for a newly trained model; best is the paper's rule)",
    )
    p.add_argument(
        "--cost-memory",
        type=cost_memory,
        default=UNSET,
        metavar="LAMBDA",
        help="the cost budget's memory in [0, 1): the floor shrinks while the executed actions' costs add up; "
        "'none' keeps it fixed (default: the copilot's saved value, none for a .zip)",
    )
    p.add_argument(
        "--trust",
        type=trust_beta,
        default=UNSET,
        metavar="BETA_C",
        help="learn whom to trust: after an episode that does not land on the target, fly that pilot "
        "cautiously, with beta BETA_C and the member's own action on overrides; 'none': never (default: the "
        "copilot's saved value, none for a .zip; experiments/results/trust.md)",
    )
    p.add_argument(
        "--trust-patience",
        type=patience,
        default=UNSET,
        metavar="EPISODES",
        help="landings in a row after which the cautious copilot trusts the pilot again; 'never': it stays "
        "cautious (default: the copilot's saved trust's, never for a new --trust)",
    )
    p.add_argument(
        "--trust-probation",
        type=patience,
        default=UNSET,
        metavar="EPISODES",
        help="after this many cautious episodes fly a trusted trial; a landed trial trusts the pilot again, a "
        "failed one doubles the wait; 'never': no trials (default: the copilot's saved trust's, never for a new "
        "--trust)",
    )
    p.add_argument(
        "--trust-cost-memory",
        type=cost_memory,
        default=UNSET,
        metavar="LAMBDA",
        help="a cost budget of this memory while cautious; 'none': no budget (default: the copilot's saved "
        "trust's, none for a new --trust)",
    )
    p.add_argument(
        "--remember-pilots",
        action="store_true",
        help="the Bayesian decoder learns from each episode's outcome which kind of pilot flies and starts "
        "the next episode from it (docs/results.md, the closed loop)",
    )
    p.add_argument(
        "--trust-relax-budget",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="fly a pilot whose last episode landed without the copilot's cost budget (a pilot not yet seen "
        "landing keeps it); --no-trust-relax-budget: keep it for all (default: the copilot's saved trust's, off "
        "for a new --trust)",
    )
    p.add_argument(
        "--decoder",
        help="intent decoder: bayes; gain-tolerant (bayes plus 150 random gain variants of the expert, for pilots "
        "tuned otherwise); adaptive (bayes, then a model of each pilot learned from their landings on "
        "the pad: AdaptiveIntentDecoder); prior; or a decoder file (.decoder.zip, safe to load) from hrlpc "
        "train-decoder, hrlpc calibrate or hrlpc play --save-decoder (default: the copilot's saved decoder, bayes for "
        "an HRLPC model .zip)",
    )
    p.add_argument(
        "--member",
        help="the HRLPC member that assists, by name or index (default: the copilot's saved member, the best "
        "member for a .zip)",
    )


def copilot_options_given(args: argparse.Namespace) -> list[str]:
    """The copilot options (``--model``, ``--alpha``, ``--decoder``, ``--trust``, ...) given on the command line:
    those whose value is not the default (``--trust none`` is given; ``--alpha 0`` too)."""
    defaults = argparse.ArgumentParser()
    add_copilot_options(defaults, required=False)
    given = [name for name in COPILOT_OPTION_DESTS if getattr(args, name, None) is not defaults.get_default(name)]
    return ["--" + name.replace("_", "-") for name in given]


def load_decoder(spec: str) -> Any:
    """``bayes``, ``gain-tolerant``, ``adaptive``, ``prior`` or the path of a saved decoder (``IntentDecoder.save``)."""
    from sb3_hrlpc.shared_control.config import decoder_from_spec

    try:
        return decoder_from_spec(spec)
    except ValueError as e:
        raise CommandError(f"--{e}") from None


def model_path(text: str) -> pathlib.Path:
    path = pathlib.Path(text)
    if path.is_dir():
        inside = path / MODEL_FILE
        hint = f" (did you mean {str(inside)!r}?)" if inside.exists() else ""
        raise CommandError(
            f"--model {text!r} is a folder{hint}; give an HRLPC model (.zip, from hrlpc train) or a copilot file "
            "(SharedControlPolicy.save)."
        )
    if not path.exists() and not pathlib.Path(f"{text}.zip").exists():
        raise CommandError(f"--model {text!r}: no such file; give an HRLPC model (.zip) or a copilot file.")
    return path


def load_saved_copilot(path: pathlib.Path | None) -> Any:
    """A copilot file (``None``: the copilot shipped with the package), as one-line errors."""
    from sb3_hrlpc import SharedControlPolicy

    if path is None:
        try:
            return SharedControlPolicy.pretrained()
        except (FileNotFoundError, ValueError) as e:
            raise CommandError(f"no --model given and {first_line(e)}") from None
    try:
        return SharedControlPolicy.load(path)
    except Exception as e:  # a truncated or foreign file fails in whichever library reads it first
        reason = first_line(e)
        if re.search(r"<_io\.\w+ object at 0x[0-9a-f]+>", reason):  # the agent stored inside the file is damaged
            raise CommandError(
                f"--model {str(path)!r} is damaged: the HRLPC model stored inside this copilot file cannot be read. "
                "Save the copilot again (SharedControlPolicy.save), or use another copy."
            ) from None
        raise CommandError(f"--model {str(path)!r}: {reason}") from None


def trust_from_args(args: argparse.Namespace, saved: Any = None) -> Any:
    """The ``OutcomeTrust`` of ``--trust`` and its ``--trust-*`` options; ``None`` for ``--trust none``; ``UNSET`` when
    neither is given (the copilot's own). Without ``--trust``, the ``--trust-*`` options change ``saved``, the
    trust saved in the copilot file."""
    from sb3_hrlpc.shared_control import OutcomeTrust

    beta = getattr(args, "trust", UNSET)
    relax = getattr(args, "trust_relax_budget", None)  # True, False (--no-trust-relax-budget) or not given
    given = {
        "--trust-patience": ("patience", getattr(args, "trust_patience", UNSET)),  # None: 'never'
        "--trust-cost-memory": ("cost_memory", getattr(args, "trust_cost_memory", UNSET)),  # None: 'none'
        "--trust-relax-budget": ("relax_budget", UNSET if relax is None else bool(relax)),
        "--trust-probation": ("probation", getattr(args, "trust_probation", UNSET)),  # None: 'never'
    }
    extras = {flag: setting for flag, setting in given.items() if setting[1] is not UNSET}
    if beta is UNSET and not extras:
        return UNSET  # the copilot's own
    if beta is None or (beta is UNSET and saved is None):
        if extras:
            where = "--trust none turns the trust off" if beta is None else "this copilot has no trust of its own"
            raise CommandError(
                f"{' and '.join(extras)} {'sets an option' if len(extras) == 1 else 'set options'} of the trust, but "
                f"{where}; give --trust BETA_C too, or drop {'it' if len(extras) == 1 else 'them'}."
            )
        return beta
    settings = saved.to_dict() if beta is UNSET else {"beta": beta, "min_q_range": 0.0}
    settings.update(dict(extras.values()))
    return OutcomeTrust(**settings)


def load_copilot(args: argparse.Namespace) -> Any:
    """The copilot named by ``--model`` (none: the shipped copilot), with the copilot options given applied.

    A copilot file (:meth:`SharedControlPolicy.save`) keeps its saved settings for the options not given; an HRLPC
    model (``.zip`` from ``hrlpc train``) gets ``CopilotConfig()``'s (alpha 0.6, beta 0.6, override with the member's
    action, the Bayesian decoder and its best member) unless told otherwise.
    """
    from sb3_hrlpc import HRLPC
    from sb3_hrlpc.shared_control.config import CopilotConfig
    from sb3_hrlpc.shared_control.copilot_file import is_copilot_file

    path = None if args.model is None else model_path(args.model)
    intent = load_decoder(args.decoder) if args.decoder is not None else None
    if path is None or path.suffix == ".pkl" or (path.exists() and is_copilot_file(path)):
        saved = load_saved_copilot(path)
        model, config, trust = saved.model, CopilotConfig.from_policy(saved), trust_from_args(args, saved.trust)
    else:
        try:
            model = HRLPC.load(path)
        except (ValueError, OSError) as e:  # a missing, damaged or foreign file: check_model_file says which
            raise CommandError(f"--model {args.model!r}: {first_line(e)}") from None
        config, trust = CopilotConfig(), trust_from_args(args)
    names = ("alpha", "beta", "min_q_range", "override_action")
    changes: dict[str, Any] = {name: getattr(args, name) for name in names if getattr(args, name, None) is not None}
    if getattr(args, "cost_memory", UNSET) is not UNSET:
        changes["cost_memory"] = args.cost_memory
    if trust is not UNSET:
        changes["trust"] = trust
    if args.member is not None:
        changes["member"] = int(args.member) if args.member.isdigit() else args.member  # an index, or a name
    if intent is not None:
        changes["decoder"] = intent
    try:
        config = dataclasses.replace(config, **changes, remember_pilots=bool(getattr(args, "remember_pilots", False)))
        try:
            decoder = config.make_decoder()
        except TypeError:
            raise CommandError(
                "--remember-pilots needs a Bayesian decoder (--decoder bayes or gain-tolerant), got "
                f"{type(config.decoder).__name__}."
            ) from None
        return config.build(model, intent=decoder)
    except (ValueError, KeyError, IndexError, TypeError) as e:  # an unknown member name or index
        raise CommandError(f"--member {args.member!r}: {first_line(e)}") from None
